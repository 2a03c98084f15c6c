# SPDX-License-Identifier: Apache-2.0
# Batch jobs over MPI ranks (include/mlid/batch.h, docs/montecarlo.md): `mpirun -np 2` and
# `mpirun -np 3 --oversubscribe` (three ranks on CI's two cores) of batch_test, `mlid aerodb`
# (the 3 x 3 Navion example) and `mlid montecarlo` (12 seeds of the HFB-320 example),
# whose files must equal the single-process run's byte for byte. A few seconds each; they
# share one lock so that two of them do not oversubscribe the cores further.

# Not in the sanitizer build: its CI job builds each test by its name as a target (these are
# scripts around the tool, not programs), and OpenMPI's own allocations would trip
# LeakSanitizer. batch_test, a program, runs there as one process.
if(MLID_SANITIZE)
  return()
endif()

# Started as if by mpirun without the module: a clear error, whether MLID_MPI is on or not.
add_test(NAME mpi_module_missing
         COMMAND ${CMAKE_COMMAND} -E env OMPI_COMM_WORLD_SIZE=2
                 MLID_MPI_MODULE=${CMAKE_CURRENT_BINARY_DIR}/no-such-dir/mlid_mpi.so
                 $<TARGET_FILE:mlid_cli> montecarlo
                 ${PROJECT_SOURCE_DIR}/examples/hfb320/estimate.toml --seeds 2)
set_tests_properties(mpi_module_missing PROPERTIES
  PASS_REGULAR_EXPRESSION "started by mpirun \\(OMPI_COMM_WORLD_SIZE is set\\) but the MPI module mlid_mpi.so could not be loaded.*MLID_MPI=ON")

# Progress: one plain line per finished seed on stderr when it is not a terminal, in
# order; nothing at all with -q.
add_test(NAME progress_lines
         COMMAND sh -c "test $(\"$0\" montecarlo \"$1\" --seeds 3 2>&1 >/dev/null | grep -cE '^seed [1-3]/3, [0-9.]+ s elapsed, [0-9.]+ s remaining$') -eq 3 && test -z \"$(\"$0\" montecarlo \"$1\" --seeds 3 -q 2>&1)\""
                 $<TARGET_FILE:mlid_cli> ${PROJECT_SOURCE_DIR}/examples/hfb320/estimate.toml)

# The 50-cell database of the scaling figures (docs/performance.md): generated, flown and
# built, so that the generator does not rot (about 15 s on a loaded 2-core machine).
add_test(NAME example_aerodb50
         COMMAND sh -c "\"$0\" \"$1\" \"$2\" && \"$2\" aerodb \"$1/cells/manifest.toml\" -q --csv \"$1/db.csv\" && test $(wc -l < \"$1/db.csv\") -eq 51"
                 ${PROJECT_SOURCE_DIR}/examples/aerodb50/generate.sh
                 ${CMAKE_CURRENT_BINARY_DIR}/aerodb50 $<TARGET_FILE:mlid_cli>)
set_tests_properties(example_aerodb50 PROPERTIES LABELS example TIMEOUT 300)

if(NOT MLID_MPI)
  return()
endif()

set(_aerodb ${CMAKE_CURRENT_BINARY_DIR}/aerodb)
file(MAKE_DIRECTORY ${_aerodb})
foreach(_file IN ITEMS case flight model)
  foreach(_cell IN ITEMS 00 01 02 10 11 12 20 21 22)
    configure_file(${PROJECT_SOURCE_DIR}/examples/aircraft/aerodb/${_file}_${_cell}.toml
                   ${_aerodb}/${_file}_${_cell}.toml COPYONLY)
  endforeach()
endforeach()
foreach(_file IN ITEMS aerodb/manifest.toml aerodb/mapping.toml navion.toml)
  configure_file(${PROJECT_SOURCE_DIR}/examples/aircraft/${_file}
                 ${CMAKE_CURRENT_BINARY_DIR}/${_file} COPYONLY)
endforeach()
add_test(NAME mpi_aerodb_records
         COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/simulate_records.sh $<TARGET_FILE:mlid_cli> ${_aerodb})
set_tests_properties(mpi_aerodb_records PROPERTIES FIXTURES_SETUP mpi_aerodb)

set(_compare ${CMAKE_CURRENT_SOURCE_DIR}/compare_ranks.sh $<TARGET_FILE:mlid_cli>
             ${MPIEXEC_EXECUTABLE})
foreach(_np IN ITEMS 2 3)
  add_test(NAME mpi_aerodb_np${_np}
           COMMAND ${_compare} ${_np} np${_np} ${_aerodb}
                   aerodb manifest.toml --csv @OUT@.csv --jsbsim @OUT@.xml --daveml @OUT@.dml)
  set_tests_properties(mpi_aerodb_np${_np} PROPERTIES FIXTURES_REQUIRED mpi_aerodb)
  add_test(NAME mpi_montecarlo_np${_np}
           COMMAND ${_compare} ${_np} np${_np} ${CMAKE_CURRENT_BINARY_DIR}
                   montecarlo ${PROJECT_SOURCE_DIR}/examples/hfb320/estimate.toml --seeds 12
                   --out @OUT@.json)
  add_test(NAME mpi_batch_test_np${_np}
           COMMAND ${CMAKE_COMMAND} -E env OMPI_ALLOW_RUN_AS_ROOT=1
                   OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 MLID_MPI_MODULE=$<TARGET_FILE:mlid_mpi>
                   ${MPIEXEC_EXECUTABLE} -np ${_np} --oversubscribe $<TARGET_FILE:batch_test>)
  set_tests_properties(mpi_aerodb_np${_np} mpi_montecarlo_np${_np} mpi_batch_test_np${_np}
                       PROPERTIES RESOURCE_LOCK mpi TIMEOUT 120 LABELS mpi)
endforeach()

# The gap diagnosis's candidate fits over two ranks (examples/gap, its three records flown
# by the example tests first): gap.json byte for byte as one process writes it.
if(MLID_BUILD_EXAMPLES)
  add_test(NAME mpi_gap_np2
           COMMAND ${_compare} 2 np2 ${PROJECT_BINARY_DIR}/examples/gap
                   gap gap.toml --out @OUT@.json)
  set_tests_properties(mpi_gap_np2 PROPERTIES RESOURCE_LOCK mpi TIMEOUT 300 LABELS mpi
                       DEPENDS "example_gap_simulate_airplane_1;example_gap_simulate_airplane_2;example_gap_simulate_airplane_3")
endif()
