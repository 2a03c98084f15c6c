# SPDX-License-Identifier: Apache-2.0
# The Python module (docs/python.md): the extension mlid._mlid and the package around it,
# laid out in the build tree as python/mlid/ (PYTHONPATH=build/python imports it) and
# installed into the prefix's dist-packages.
# NO_EXTRAS: no LTO (a minute of serial link on this 2-core machine) and no stripping.
pybind11_add_module(_mlid MODULE NO_EXTRAS src/mlid_python.cc)
target_link_libraries(_mlid PRIVATE mlid::mlid)
mlid_target_warnings(_mlid)
set(MLID_PYTHON_PACKAGE_DIR "${PROJECT_BINARY_DIR}/python/mlid")
set_target_properties(_mlid PROPERTIES LIBRARY_OUTPUT_DIRECTORY "${MLID_PYTHON_PACKAGE_DIR}")
configure_file(mlid/__init__.py "${MLID_PYTHON_PACKAGE_DIR}/__init__.py" COPYONLY)

# Debian's own packages go to lib/python3/dist-packages under /usr; a local prefix is read
# from lib/python3.X/dist-packages (both are on Debian's sys.path for their prefix).
if(CMAKE_INSTALL_PREFIX STREQUAL "/usr")
  set(_python_dir "lib/python3/dist-packages")
else()
  set(_python_dir "lib/python${Python3_VERSION_MAJOR}.${Python3_VERSION_MINOR}/dist-packages")
endif()
set(MLID_PYTHON_INSTALL_DIR "${_python_dir}" CACHE STRING
    "Where cmake --install puts the mlid package, relative to the prefix")
# The installed module finds the installed libmlid relative to itself.
file(RELATIVE_PATH _to_lib "/prefix/${MLID_PYTHON_INSTALL_DIR}/mlid"
     "/prefix/${CMAKE_INSTALL_LIBDIR}")
set_target_properties(_mlid PROPERTIES INSTALL_RPATH "$ORIGIN/${_to_lib}")
install(TARGETS _mlid LIBRARY DESTINATION "${MLID_PYTHON_INSTALL_DIR}/mlid")
install(FILES mlid/__init__.py DESTINATION "${MLID_PYTHON_INSTALL_DIR}/mlid")
