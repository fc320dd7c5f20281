cmake_minimum_required(VERSION 3.18)
project(mjdefgrasp LANGUAGES CXX)

# Data the package reads at run time: installed next to the Python modules so that an installed
# mjdefgrasp finds them exactly as a source checkout does (mjdefgrasp/_paths.py).
install(DIRECTORY models/ DESTINATION models)
install(DIRECTORY xml_templates/ DESTINATION xml_templates)

# The co-rotational elasticity plugin (mjdefgrasp/elasticity/plugin/).
if(EXISTS "${CMAKE_CURRENT_SOURCE_DIR}/mjdefgrasp/elasticity/plugin/CMakeLists.txt")
  add_subdirectory(mjdefgrasp/elasticity/plugin)
endif()
