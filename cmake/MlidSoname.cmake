# SPDX-License-Identifier: Apache-2.0
# mlid_soname(<var> <library file>): the soname of a shared library (libmatio.so.11), the
# name the dynamic loader finds it by at run time. Read from the ELF header with objdump
# when there is one, else taken from the versioned file name the link points to.
function(mlid_soname var library)
  get_filename_component(real "${library}" REALPATH)
  set(soname "")
  if(CMAKE_OBJDUMP)
    execute_process(COMMAND "${CMAKE_OBJDUMP}" -p "${real}" OUTPUT_VARIABLE dump
                    ERROR_QUIET RESULT_VARIABLE status)
    if(status EQUAL 0 AND dump MATCHES "SONAME +([^ \n]+)")
      set(soname "${CMAKE_MATCH_1}")
    endif()
  endif()
  if(NOT soname)
    get_filename_component(file "${real}" NAME)
    string(REGEX REPLACE "^(.*\\.so\\.[0-9]+).*$" "\\1" soname "${file}")
  endif()
  if(NOT soname MATCHES "\\.so")
    message(FATAL_ERROR "cannot find the soname of ${library}")
  endif()
  set(${var} "${soname}" PARENT_SCOPE)
endfunction()
