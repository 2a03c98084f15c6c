# SPDX-License-Identifier: Apache-2.0
# Google Benchmark programs; results and the machine they ran on are in docs/performance.md.
find_package(benchmark REQUIRED)
foreach(name IN ITEMS output_error_benchmark large_case_benchmark filter_error_benchmark
                     many_manoeuvres_benchmark gap_benchmark)
  add_executable(${name} ${name}.cc)
  target_link_libraries(${name} PRIVATE mlid::mlid benchmark::benchmark)
  mlid_target_warnings(${name})
  target_include_directories(${name} PRIVATE "${PROJECT_SOURCE_DIR}/tests")
  target_compile_definitions(${name} PRIVATE
    MLID_SHARED_DATA_DIR="${MLID_SHARED_DATA_DIR}"
    MLID_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
endforeach()

# The coloured-residual correction alone, at reference case 1's shapes (docs/performance.md).
add_executable(coloured_residual_benchmark coloured_residual_benchmark.cc)
target_link_libraries(coloured_residual_benchmark PRIVATE mlid::mlid benchmark::benchmark)
mlid_target_warnings(coloured_residual_benchmark)

# mlid aerodb over 50 flight conditions at 1 and 2 threads (docs/performance.md).
add_executable(aerodb_benchmark aerodb_benchmark.cc)
target_link_libraries(aerodb_benchmark PRIVATE mlid::mlid benchmark::benchmark)
mlid_target_warnings(aerodb_benchmark)

# Simulation speed of the 6-DOF aircraft model (docs/aircraft-model.md).
add_executable(aircraft_benchmark aircraft_benchmark.cc)
target_link_libraries(aircraft_benchmark PRIVATE mlid::mlid benchmark::benchmark)
mlid_target_warnings(aircraft_benchmark)
target_include_directories(aircraft_benchmark PRIVATE "${PROJECT_SOURCE_DIR}/tests")

# The CLI as a whole process on the reference cases, beside an empty C program, and the
# cases' parts (read, estimate, write) in process (docs/performance.md, issue 11).
enable_language(C)
add_executable(empty_program empty_program.c)
add_executable(whole_process_benchmark whole_process_benchmark.cc)
target_link_libraries(whole_process_benchmark PRIVATE mlid::mlid benchmark::benchmark)
mlid_target_warnings(whole_process_benchmark)
target_compile_definitions(whole_process_benchmark PRIVATE
  MLID_SHARED_DATA_DIR="${MLID_SHARED_DATA_DIR}"
  MLID_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
  MLID_CLI_PATH="$<TARGET_FILE:mlid_cli>"
  MLID_EMPTY_PROGRAM_PATH="$<TARGET_FILE:empty_program>")
add_dependencies(whole_process_benchmark mlid_cli empty_program)
