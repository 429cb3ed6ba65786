cmake_minimum_required(VERSION 3.18)
project(soacosim LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
add_compile_options(-Wall -Wextra)

find_package(Python 3.10 REQUIRED COMPONENTS Interpreter Development.Module)

# Eigen 3.4 comes from the cmeel-eigen wheel (a build requirement), not from the system.
execute_process(COMMAND "${Python_EXECUTABLE}" -m cmeel cmake
                OUTPUT_VARIABLE CMEEL_PREFIX OUTPUT_STRIP_TRAILING_WHITESPACE)
list(APPEND CMAKE_PREFIX_PATH "${CMEEL_PREFIX}")
find_package(Eigen3 3.4 REQUIRED NO_MODULE)

execute_process(COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
                OUTPUT_VARIABLE nanobind_ROOT OUTPUT_STRIP_TRAILING_WHITESPACE)
find_package(nanobind CONFIG REQUIRED)

# The SOA core: one static library shared by the Python bindings and the FMU.
add_library(soa_core STATIC plant/cpp/soa.cpp)
target_include_directories(soa_core PUBLIC plant/cpp)
target_link_libraries(soa_core PUBLIC Eigen3::Eigen)
target_compile_options(soa_core PRIVATE -O3)

nanobind_add_module(_soa NB_STATIC plant/cpp/bindings.cpp)
target_link_libraries(_soa PRIVATE soa_core)
target_compile_options(_soa PRIVATE -O3)
install(TARGETS _soa LIBRARY DESTINATION plant)

# The compiled step of controllers.AdaptiveCTC, on the same core. ActcCore
# (controllers/cpp/actc_core.hpp) is compiled here for the Python block and again in _engine
# for its native kernel: both without contraction into fused multiply-adds, so the two copies
# round alike on every CPU (aarch64 and -march builds contract by default), as the 1e-12
# bound between the engines needs.
nanobind_add_module(_adaptive_native NB_STATIC controllers/cpp/adaptive_native.cpp)
target_link_libraries(_adaptive_native PRIVATE soa_core)
target_compile_options(_adaptive_native PRIVATE -O3 -ffp-contract=off)
install(TARGETS _adaptive_native LIBRARY DESTINATION controllers)

# The native engine of cosim.Master and the controllers' native kernels: one
# module, so both share the Kernel type (controllers/cpp/kernel_handle.hpp).
nanobind_add_module(_engine NB_STATIC cosim/cpp/engine.cpp controllers/cpp/kernels.cpp)
target_include_directories(_engine PRIVATE controllers/cpp cosim/cpp)
target_link_libraries(_engine PRIVATE soa_core ${CMAKE_DL_LIBS})
# No fused multiply-add, for the whole module (engine.cpp and kernels.cpp): the engine's
# instants t0 + k H and the kernels' arithmetic round as the Python master's numpy does (the
# kernels' deliberate fused steps, which repeat OpenBLAS's, are explicit std::fma), so both
# engines agree bit for bit here and within 1e-12 on other CPUs. soa_core needs no flag: both
# engines call the same compiled core.
target_compile_options(_engine PRIVATE -O3 -ffp-contract=off)
install(TARGETS _engine LIBRARY DESTINATION cosim/core)
install(FILES controllers/cpp/soacosim_kernel.h DESTINATION cosim/include)  # user kernels' ABI

# The FMU binary (fmu/CMakeLists.txt), when present.
if(EXISTS "${CMAKE_CURRENT_SOURCE_DIR}/fmu/CMakeLists.txt")
  add_subdirectory(fmu)
endif()
