# SPDX-License-Identifier: Apache-2.0
# The Python module's tests (pytest with the interpreter the module was built for) and the
# matplotlib example, when the module is built (MLID_PYTHON); the Octave example reading the
# .mat result whenever octave-cli is found and the examples are built.
if(MLID_PYTHON)
  set(_python_env
      "PYTHONPATH=${PROJECT_BINARY_DIR}/python"
      "MLID_SOURCE_DIR=${PROJECT_SOURCE_DIR}"
      "MLID_CLI=$<TARGET_FILE:mlid_cli>"
      "MLID_SHARED_DATA=${MLID_SHARED_DATA_DIR}"
      "MLID_REQUIRE_REFERENCE_DATA=$<BOOL:${MLID_REQUIRE_REFERENCE_DATA}>"
      "PYTHONDONTWRITEBYTECODE=1"
      "MPLBACKEND=Agg")
  foreach(_test IN ITEMS reference_case records models callbacks errors mat_result predict
                         filter_error batch)
    add_test(NAME python_${_test}
             COMMAND ${Python3_EXECUTABLE} -m pytest -q -p no:cacheprovider
                     ${CMAKE_CURRENT_SOURCE_DIR}/test_${_test}.py
             WORKING_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR})
    set_tests_properties(python_${_test} PROPERTIES ENVIRONMENT "${_python_env}" LABELS python
                         TIMEOUT 300)
  endforeach()

  add_test(NAME example_python_plot_fit
           COMMAND ${Python3_EXECUTABLE} examples/python/plot_fit.py
                   --out ${CMAKE_CURRENT_BINARY_DIR}/hfb320_fit.png
           WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
  set_tests_properties(example_python_plot_fit PROPERTIES ENVIRONMENT "${_python_env}"
                       LABELS "python;example")
endif()

# Octave (Debian's octave, scripts/install-deps.sh) reads the .mat result of mlid estimate;
# an example, so not in builds without them (the sanitizer job builds each test's target).
find_program(MLID_OCTAVE octave-cli)
if(MLID_OCTAVE AND MLID_BUILD_EXAMPLES)
  add_test(NAME example_octave_write_mat
           COMMAND mlid_cli estimate examples/hfb320/estimate.toml -q
                   --mat ${CMAKE_CURRENT_BINARY_DIR}/hfb320_result.mat
           WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
  set_tests_properties(example_octave_write_mat PROPERTIES LABELS example)
  add_test(NAME example_octave_read_result
           COMMAND ${MLID_OCTAVE} --no-gui --norc --quiet examples/octave/read_result.m
                   ${CMAKE_CURRENT_BINARY_DIR}/hfb320_result.mat
           WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
  set_tests_properties(example_octave_read_result PROPERTIES LABELS example
                       DEPENDS example_octave_write_mat)
endif()
