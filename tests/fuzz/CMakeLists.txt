# SPDX-License-Identifier: Apache-2.0
# libFuzzer harnesses of the readers (MLID_FUZZ=ON, clang). Run one with its seed corpus:
#   build/tests/fuzz/fuzz_csv -max_total_time=60 corpus-dir tests/fuzz/corpus/csv
# (the first folder collects what the run finds; the seed folders are only read).
set(MLID_FUZZ_TARGETS
  ascii
  case
  csv
  daveml
  derivative_set
  flight
  jsbsim
  manifest
  mat
  model
)
foreach(name IN LISTS MLID_FUZZ_TARGETS)
  add_executable(fuzz_${name} fuzz_${name}.cc)
  target_link_libraries(fuzz_${name} PRIVATE mlid::mlid)
  target_compile_definitions(fuzz_${name} PRIVATE MLID_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
  target_link_options(fuzz_${name} PRIVATE -fsanitize=fuzzer)
  mlid_target_warnings(fuzz_${name})
endforeach()
