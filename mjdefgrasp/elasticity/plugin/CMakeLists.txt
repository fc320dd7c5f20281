# The co-rotational elasticity engine plugin, compiled against the headers and library shipped in
# the mujoco wheel (no MuJoCo source tree needed).
cmake_minimum_required(VERSION 3.18)
project(mjdefgrasp_corotational LANGUAGES CXX)

find_package(Python COMPONENTS Interpreter REQUIRED)

# Locate the mujoco wheel without importing it (importing would load libmujoco into the build).
execute_process(
  COMMAND "${Python_EXECUTABLE}" -c
          "import importlib.util; print(importlib.util.find_spec('mujoco').submodule_search_locations[0])"
  OUTPUT_VARIABLE MJDEFGRASP_MUJOCO_DIR
  OUTPUT_STRIP_TRAILING_WHITESPACE
  RESULT_VARIABLE _mujoco_found)
if(NOT _mujoco_found EQUAL 0 OR NOT EXISTS "${MJDEFGRASP_MUJOCO_DIR}/include/mujoco/mujoco.h")
  message(FATAL_ERROR "mujoco wheel with headers not found (looked in '${MJDEFGRASP_MUJOCO_DIR}')")
endif()
file(GLOB _mujoco_libs "${MJDEFGRASP_MUJOCO_DIR}/libmujoco.so.*" "${MJDEFGRASP_MUJOCO_DIR}/libmujoco*.dylib")
list(LENGTH _mujoco_libs _n_mujoco_libs)
if(_n_mujoco_libs EQUAL 0)
  message(FATAL_ERROR "libmujoco not found in ${MJDEFGRASP_MUJOCO_DIR}")
endif()
list(GET _mujoco_libs 0 MJDEFGRASP_MUJOCO_LIB)
message(STATUS "mjdefgrasp: building the corotational plugin against ${MJDEFGRASP_MUJOCO_LIB}")

add_library(mjdefgrasp_corotational SHARED corotational.cc)
set_target_properties(mjdefgrasp_corotational PROPERTIES
  CXX_STANDARD 17
  CXX_STANDARD_REQUIRED ON
  CXX_VISIBILITY_PRESET hidden
  # Installed next to site-packages/mujoco: find libmujoco there even if Python has not loaded it.
  INSTALL_RPATH "$ORIGIN/../../mujoco")
target_include_directories(mjdefgrasp_corotational PRIVATE "${MJDEFGRASP_MUJOCO_DIR}/include")
target_link_libraries(mjdefgrasp_corotational PRIVATE "${MJDEFGRASP_MUJOCO_LIB}")
target_compile_options(mjdefgrasp_corotational PRIVATE -O2)

install(TARGETS mjdefgrasp_corotational LIBRARY DESTINATION elasticity)
