cmake_minimum_required(VERSION 3.18...3.30)
project(msph_core LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Python 3.11 COMPONENTS Interpreter Development.Module REQUIRED)
execute_process(
  COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
  OUTPUT_STRIP_TRAILING_WHITESPACE OUTPUT_VARIABLE nanobind_ROOT)
find_package(nanobind CONFIG REQUIRED)
find_package(OpenMP REQUIRED COMPONENTS CXX)

nanobind_add_module(_core NB_STATIC
  cpp/bindings.cpp
  cpp/bindings_conduction.cpp
  cpp/bindings_operators.cpp
  cpp/bindings_physics.cpp
  cpp/bindings_stage.cpp
  cpp/conduction.cpp
  cpp/conduction_apply.cpp
  cpp/neighbours.cpp
  cpp/msph_operator.cpp
  cpp/msph_lattice.cpp
  cpp/msph_apply.cpp
  cpp/physics_terms.cpp
  cpp/stage.cpp
  benchmarks/reference_kernel.cpp)
target_include_directories(_core PRIVATE cpp benchmarks)
target_link_libraries(_core PRIVATE OpenMP::OpenMP_CXX)
# -O3 without -ffast-math: results must be reproducible and IEEE-exact across thread counts.
# -ffp-contract=off: no fused multiply-adds behind our back, so that every path through a
# sum (row by row, swept as a run, any thread or rank) rounds identically. -fno-math-errno: the
# same values (sqrt is the correctly rounded instruction either way), without the test and call
# of libm's sqrt that GCC otherwise puts after each square root for errno's sake (80 in the core)
target_compile_options(_core PRIVATE -O3 -ffp-contract=off -fno-math-errno -Wall -Wextra)
target_compile_definitions(_core PRIVATE "MSPH_BUILD_TYPE=\"${CMAKE_BUILD_TYPE}\"")
install(TARGETS _core LIBRARY DESTINATION msph)
