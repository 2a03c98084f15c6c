# SPDX-License-Identifier: Apache-2.0
# Every example is built and run by CTest (label "example"), from the source root.
add_executable(estimate_hfb320 estimate_hfb320.cc)
target_link_libraries(estimate_hfb320 PRIVATE mlid::mlid)
mlid_target_warnings(estimate_hfb320)
add_executable(simulate_gust gust/simulate_gust.cc)
target_link_libraries(simulate_gust PRIVATE mlid::mlid)
mlid_target_warnings(simulate_gust)

if(MLID_BUILD_TESTS)
  add_test(NAME example_estimate_hfb320_cxx
           COMMAND estimate_hfb320 examples/hfb320/hfb320_3211.csv
           WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
  add_test(NAME example_simulate_hfb320
           COMMAND mlid_cli simulate examples/hfb320/simulate.toml
                   --out ${CMAKE_CURRENT_BINARY_DIR}/hfb320_3211.csv
           WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
  # The shipped record is exactly what simulate.toml generates.
  add_test(NAME example_shipped_record_is_reproducible
           COMMAND ${CMAKE_COMMAND} -E compare_files
                   ${PROJECT_SOURCE_DIR}/examples/hfb320/hfb320_3211.csv
                   ${CMAKE_CURRENT_BINARY_DIR}/hfb320_3211.csv)
  set_tests_properties(example_shipped_record_is_reproducible PROPERTIES
                       DEPENDS example_simulate_hfb320)
  add_test(NAME example_estimate_hfb320_cli
           COMMAND mlid_cli estimate examples/hfb320/estimate.toml
                   --out ${CMAKE_CURRENT_BINARY_DIR}/hfb320_result.json
           WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
  # The held-out record is exactly what simulate_doublet.toml generates, and the
  # estimate predicts it.
  add_test(NAME example_simulate_hfb320_doublet
           COMMAND mlid_cli simulate examples/hfb320/simulate_doublet.toml
                   --out ${CMAKE_CURRENT_BINARY_DIR}/hfb320_doublet.csv
           WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
  add_test(NAME example_shipped_held_out_record_is_reproducible
           COMMAND ${CMAKE_COMMAND} -E compare_files
                   ${PROJECT_SOURCE_DIR}/examples/hfb320/hfb320_doublet.csv
                   ${CMAKE_CURRENT_BINARY_DIR}/hfb320_doublet.csv)
  add_test(NAME example_predict_held_out_cli
           COMMAND mlid_cli predict examples/hfb320/predict_doublet.toml
                   --parameters ${CMAKE_CURRENT_BINARY_DIR}/hfb320_result.json
           WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
  set_tests_properties(example_shipped_held_out_record_is_reproducible PROPERTIES
                       DEPENDS example_simulate_hfb320_doublet)
  set_tests_properties(example_predict_held_out_cli PROPERTIES
                       DEPENDS example_estimate_hfb320_cli)
  set_tests_properties(example_simulate_hfb320_doublet
                       example_shipped_held_out_record_is_reproducible
                       example_predict_held_out_cli PROPERTIES LABELS example)
  set_tests_properties(example_estimate_hfb320_cxx example_simulate_hfb320
                       example_shipped_record_is_reproducible example_estimate_hfb320_cli
                       PROPERTIES LABELS example)
  # The 6-DOF aircraft model (examples/aircraft): fly a 3-2-1-1 and a bank-to-bank
  # programme from trim, then estimate the longitudinal derivatives from the 3-2-1-1 record
  # (the case and its model are copied next to the record the first test writes).
  set(_aircraft_out ${CMAKE_CURRENT_BINARY_DIR}/aircraft)
  file(MAKE_DIRECTORY ${_aircraft_out})
  configure_file(aircraft/estimate_longitudinal.toml ${_aircraft_out}/estimate_longitudinal.toml
                 COPYONLY)
  configure_file(aircraft/navion_longitudinal.toml ${_aircraft_out}/navion_longitudinal.toml
                 COPYONLY)
  foreach(_file IN ITEMS estimate_aircraft.toml flight_3211.toml navion.toml)
    configure_file(aircraft/${_file} ${_aircraft_out}/${_file} COPYONLY)
  endforeach()
  add_test(NAME example_simulate_aircraft_3211
           COMMAND mlid_cli simulate examples/aircraft/flight_3211.toml
                   --out ${_aircraft_out}/navion_3211.csv
           WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
  add_test(NAME example_simulate_aircraft_bank_to_bank
           COMMAND mlid_cli simulate examples/aircraft/flight_bank_to_bank.toml
                   --out ${_aircraft_out}/navion_bank_to_bank.csv
           WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
  # Exit status 4: converged, with the warning that the corrected sigma of CDa is 5 times
  # its Cramer-Rao sigma (the longitudinal model leaves part of the 6-DOF record's motion
  # in the residuals).
  add_test(NAME example_estimate_aircraft_longitudinal
           COMMAND sh -c "\"$0\" estimate \"$1\" --out \"$2\"; test $? -eq 4"
                   $<TARGET_FILE:mlid_cli> ${_aircraft_out}/estimate_longitudinal.toml
                   ${_aircraft_out}/navion_longitudinal_result.json
           WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
  set_tests_properties(example_estimate_aircraft_longitudinal PROPERTIES
                       DEPENDS example_simulate_aircraft_3211)
  # The same derivatives with the aircraft model of the flight file as the model ([aircraft]).
  # Exit status 4: converged, white residuals, with the warning that the frozen input beta
  # is constant to the last digit (the simulated wings-level record has no sideslip at all).
  add_test(NAME example_estimate_aircraft_model
           COMMAND sh -c "\"$0\" estimate \"$1\" --out \"$2\"; test $? -eq 4"
                   $<TARGET_FILE:mlid_cli> ${_aircraft_out}/estimate_aircraft.toml
                   ${_aircraft_out}/navion_aircraft_result.json
           WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
  set_tests_properties(example_estimate_aircraft_model PROPERTIES
                       DEPENDS example_simulate_aircraft_3211 LABELS example)
  set_tests_properties(example_simulate_aircraft_3211 example_simulate_aircraft_bank_to_bank
                       example_estimate_aircraft_longitudinal PROPERTIES LABELS example)
  # An aero database over a 3 x 3 grid (airspeed x altitude): every cell's record is flown
  # by `mlid simulate` first, then `mlid aerodb` estimates and exports; the exports are
  # validated against the schemas when ../shared/schemas is there.
  # mlid gap (examples/gap, docs/gap.md): the airplane (the Navion with C_mq 30 % stronger)
  # flies three seeded 3-2-1-1 records; the shipped Navion is the simulator. The diagnosis
  # must say "derivative" (C_mq). The simulator case reads ../aircraft/flight_3211.toml,
  # so the records and the gap files go beside the aircraft copies above.
  set(_gap_out ${CMAKE_CURRENT_BINARY_DIR}/gap)
  file(MAKE_DIRECTORY ${_gap_out})
  foreach(_file IN ITEMS gap.toml simulator.toml)
    configure_file(gap/${_file} ${_gap_out}/${_file} COPYONLY)
  endforeach()
  set(_gap_records)
  foreach(_seed IN ITEMS 1 2 3)
    add_test(NAME example_gap_simulate_airplane_${_seed}
             COMMAND mlid_cli simulate examples/gap/airplane_3211.toml
                     --out ${_gap_out}/airplane_${_seed}.csv --seed ${_seed}
             WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
    set_tests_properties(example_gap_simulate_airplane_${_seed} PROPERTIES LABELS example)
    list(APPEND _gap_records example_gap_simulate_airplane_${_seed})
  endforeach()
  add_test(NAME example_gap
           COMMAND sh -c "\"$0\" gap \"$1\" --out \"$2\" && grep -q '\"verdict\": \"derivative\"' \"$2\""
                   $<TARGET_FILE:mlid_cli> ${_gap_out}/gap.toml ${_gap_out}/gap.json
           WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
  set_tests_properties(example_gap PROPERTIES LABELS example DEPENDS "${_gap_records}")
  set(_aerodb_out ${_aircraft_out}/aerodb)
  file(MAKE_DIRECTORY ${_aerodb_out})
  file(GLOB _aerodb_inputs ${CMAKE_CURRENT_SOURCE_DIR}/aircraft/aerodb/*.toml)
  set(_aerodb_records)
  foreach(_file IN LISTS _aerodb_inputs)
    get_filename_component(_name ${_file} NAME)
    configure_file(${_file} ${_aerodb_out}/${_name} COPYONLY)
    if(_name MATCHES "^flight_(.*)\\.toml$")
      set(_cell ${CMAKE_MATCH_1})
      add_test(NAME example_aerodb_simulate_${_cell}
               COMMAND mlid_cli simulate examples/aircraft/aerodb/${_name}
                       --out ${_aerodb_out}/record_${_cell}.csv
               WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
      set_tests_properties(example_aerodb_simulate_${_cell} PROPERTIES LABELS example)
      list(APPEND _aerodb_records example_aerodb_simulate_${_cell})
    endif()
  endforeach()
  add_test(NAME example_aerodb
           COMMAND mlid_cli aerodb ${_aerodb_out}/manifest.toml
                   --jsbsim ${_aerodb_out}/navion.xml --daveml ${_aerodb_out}/navion.dml
                   --csv ${_aerodb_out}/navion.csv
           WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
  set_tests_properties(example_aerodb PROPERTIES LABELS example DEPENDS "${_aerodb_records}")
  set(_schemas ${PROJECT_SOURCE_DIR}/../shared/schemas)
  find_program(MLID_XMLLINT xmllint)
  if(EXISTS ${_schemas}/jsbsim/JSBSim.xsd AND MLID_XMLLINT)
    add_test(NAME example_aerodb_jsbsim_validates
             COMMAND ${MLID_XMLLINT} --noout --nonet --schema ${_schemas}/jsbsim/JSBSim.xsd
                     ${_aerodb_out}/navion.xml)
    add_test(NAME example_aerodb_daveml_validates
             COMMAND ${CMAKE_COMMAND} -E env XML_CATALOG_FILES=${_schemas}/daveml/catalog.xml
                     ${MLID_XMLLINT} --noout --nonet --valid ${_aerodb_out}/navion.dml)
    set_tests_properties(example_aerodb_jsbsim_validates example_aerodb_daveml_validates
                         PROPERTIES LABELS example DEPENDS example_aerodb)
  elseif(MLID_REQUIRE_REFERENCE_DATA)
    message(FATAL_ERROR "MLID_REQUIRE_REFERENCE_DATA: ${_schemas} or xmllint is missing")
  endif()
  # Coloured process noise (examples/gust): simulate a record with an alpha gust, estimate
  # the derivatives with the gust's break frequency by filter error, smooth the gust state.
  # The case and the model are copied into the same layout next to the record.
  set(_gust_out ${CMAKE_CURRENT_BINARY_DIR}/gust)
  file(MAKE_DIRECTORY ${_gust_out})
  configure_file(gust/estimate_gust.toml ${_gust_out}/estimate_gust.toml COPYONLY)
  configure_file(models/attas_short_period.toml
                 ${CMAKE_CURRENT_BINARY_DIR}/models/attas_short_period.toml COPYONLY)
  add_test(NAME example_gust_simulate
           COMMAND simulate_gust examples/models/attas_short_period.toml
                   ${_gust_out}/attas_gust.csv
           WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
  add_test(NAME example_gust_estimate
           COMMAND mlid_cli estimate ${_gust_out}/estimate_gust.toml
                   --out ${_gust_out}/gust_result.json
           WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
  add_test(NAME example_gust_smooth
           COMMAND mlid_cli smooth ${_gust_out}/estimate_gust.toml
                   --parameters ${_gust_out}/gust_result.json --out ${_gust_out}/gust_states.csv
           WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
  configure_file(gust/estimate_gust_discrete.toml ${_gust_out}/estimate_gust_discrete.toml
                 COPYONLY)
  add_test(NAME example_gust_estimate_discrete
           COMMAND mlid_cli estimate ${_gust_out}/estimate_gust_discrete.toml
                   --out ${_gust_out}/gust_discrete_result.json
           WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
  set_tests_properties(example_gust_estimate example_gust_estimate_discrete PROPERTIES
                       DEPENDS example_gust_simulate)
  set_tests_properties(example_gust_smooth PROPERTIES DEPENDS example_gust_estimate)
  set_tests_properties(example_gust_simulate example_gust_estimate example_gust_smooth
                       example_gust_estimate_discrete PROPERTIES LABELS example)
  # Flight-path reconstruction (examples/reconstruct): simulate a record with biased
  # accelerometers and gyros, then the data-compatibility check estimates the sensor errors
  # and writes the corrected record. The case and the kinematic model are copied into the
  # same layout next to the record.
  set(_reconstruct_out ${CMAKE_CURRENT_BINARY_DIR}/reconstruct)
  file(MAKE_DIRECTORY ${_reconstruct_out})
  configure_file(reconstruct/reconstruct.toml ${_reconstruct_out}/reconstruct.toml COPYONLY)
  configure_file(models/kinematics.toml ${CMAKE_CURRENT_BINARY_DIR}/models/kinematics.toml
                 COPYONLY)
  add_test(NAME example_reconstruct_simulate
           COMMAND mlid_cli simulate examples/reconstruct/simulate.toml
                   --out ${_reconstruct_out}/flight.csv
           WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
  add_test(NAME example_reconstruct
           COMMAND mlid_cli reconstruct ${_reconstruct_out}/reconstruct.toml
                   --out ${_reconstruct_out}/result.json --record ${_reconstruct_out}/corrected.csv
           WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
  set_tests_properties(example_reconstruct PROPERTIES DEPENDS example_reconstruct_simulate)
  set_tests_properties(example_reconstruct_simulate example_reconstruct PROPERTIES
                       LABELS example)
  # Filter error and smoothing of the reference-case flight record (not shipped: run
  # only where the shared data are).
  if(EXISTS "${MLID_SHARED_DATA_DIR}/fvsysid-flt_data/hfb320_1_10.asc")
    add_test(NAME example_estimate_filter_error_cli
             COMMAND mlid_cli estimate examples/hfb320/estimate_filter_error.toml
                     --out ${CMAKE_CURRENT_BINARY_DIR}/hfb320_fe.json
             WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
    add_test(NAME example_smooth_cli
             COMMAND mlid_cli smooth examples/hfb320/estimate_filter_error.toml
                     --parameters ${CMAKE_CURRENT_BINARY_DIR}/hfb320_fe.json
                     --out ${CMAKE_CURRENT_BINARY_DIR}/hfb320_smoothed.csv
             WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
    set_tests_properties(example_smooth_cli PROPERTIES DEPENDS example_estimate_filter_error_cli)
    set_tests_properties(example_estimate_filter_error_cli example_smooth_cli PROPERTIES
                         LABELS example
                         ENVIRONMENT "MLID_SHARED_DATA=${MLID_SHARED_DATA_DIR}")
  endif()
endif()
