cmake_minimum_required(VERSION 3.20)
project(gcrl VERSION 0.1.0 DESCRIPTION "Goal-conditioned RL with transformer policies, header-only C++20"
        LANGUAGES CXX)

option(GCRL_BUILD_TESTS "Build the doctest unit tests" ${PROJECT_IS_TOP_LEVEL})
option(GCRL_BUILD_EXAMPLES "Build the example programs (gcsl, ...)" ${PROJECT_IS_TOP_LEVEL})
option(GCRL_BUILD_BENCHMARKS "Build the Google Benchmark microbenchmarks" ${PROJECT_IS_TOP_LEVEL})
# Tests at -O1 with assert() and Eigen's own checks on: twice as fast to compile as -O3, and
# every out-of-bounds access in a test stops it. The examples, which the CLI tests run, keep
# the build type's flags, so optimised code is still run end to end.
option(GCRL_CHECKED_TESTS "Build the tests at -O1 with assertions on, whatever the build type" ON)
option(GCRL_NATIVE "Compile the project's own programs for this processor (-march=native)" ON)
option(GCRL_SANITIZE "Build the project's own programs with AddressSanitizer + UBSan" OFF)
option(GCRL_WITH_HDF5 "Build the gcrl::hdf5 component: offline datasets in D4RL's HDF5 layout (libhdf5-dev)" ON)

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

include(GNUInstallDirs)
include(CMakePackageConfigHelpers)

find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(mujoco REQUIRED)
find_package(box2d REQUIRED)
find_package(Threads REQUIRED)

# ---- the library: one INTERFACE target ---------------------------------------------
add_library(gcrl INTERFACE)
add_library(gcrl::gcrl ALIAS gcrl)
target_include_directories(gcrl INTERFACE
  $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_compile_features(gcrl INTERFACE cxx_std_20)
target_link_libraries(gcrl INTERFACE Eigen3::Eigen mujoco::mujoco box2d::box2d Threads::Threads)

install(DIRECTORY include/gcrl DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
install(TARGETS gcrl EXPORT gcrlTargets)
set(gcrl_cmake_dir ${CMAKE_INSTALL_LIBDIR}/cmake/gcrl)
install(EXPORT gcrlTargets NAMESPACE gcrl:: DESTINATION ${gcrl_cmake_dir})
configure_package_config_file(cmake/gcrlConfig.cmake.in ${PROJECT_BINARY_DIR}/gcrlConfig.cmake
  INSTALL_DESTINATION ${gcrl_cmake_dir})
# Header-only and architecture-independent, but it pins its dependencies' ABI: keep it per arch.
write_basic_package_version_file(${PROJECT_BINARY_DIR}/gcrlConfigVersion.cmake
  COMPATIBILITY SameMinorVersion)
install(FILES ${PROJECT_BINARY_DIR}/gcrlConfig.cmake ${PROJECT_BINARY_DIR}/gcrlConfigVersion.cmake
  DESTINATION ${gcrl_cmake_dir})

# ---- optional component gcrl::hdf5: gcrl/data/d4rl_hdf5.hpp (HDF5's C API) ----------
# Its own export set, so find_package(gcrl) without COMPONENTS hdf5 never looks for HDF5.
if(GCRL_WITH_HDF5)
  enable_language(C)  # CMake's FindHDF5 compiles a C test program
  find_package(HDF5 REQUIRED COMPONENTS C)
  add_library(gcrl_hdf5 INTERFACE)
  add_library(gcrl::hdf5 ALIAS gcrl_hdf5)
  set_target_properties(gcrl_hdf5 PROPERTIES EXPORT_NAME hdf5)
  target_link_libraries(gcrl_hdf5 INTERFACE gcrl HDF5::HDF5)
  install(TARGETS gcrl_hdf5 EXPORT gcrlHdf5Targets)
  install(EXPORT gcrlHdf5Targets NAMESPACE gcrl:: DESTINATION ${gcrl_cmake_dir})
endif()

# ---- the project's own programs: warnings are errors ------------------------------
add_library(gcrl_project_options INTERFACE)
target_compile_options(gcrl_project_options INTERFACE -Wall -Wextra -Wpedantic -Werror)
# GCC 12 false positives inside system headers at -O3 with AVX-512: Eigen's packet ops
# through _mm512_undefined_ps (GCC bug 105593) and std::string concatenation (GCC bug 105329).
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU" AND CMAKE_CXX_COMPILER_VERSION VERSION_LESS 13)
  # Under the sanitizers the same false positive surfaces as -Wuninitialized: kept as a warning.
  target_compile_options(gcrl_project_options INTERFACE -Wno-maybe-uninitialized -Wno-restrict
                         -Wno-error=uninitialized)
endif()
if(GCRL_NATIVE)
  target_compile_options(gcrl_project_options INTERFACE -march=native)
endif()
if(GCRL_SANITIZE)
  target_compile_options(gcrl_project_options INTERFACE -fsanitize=address,undefined -fno-omit-frame-pointer
                         -fno-sanitize-recover=undefined)
  target_link_options(gcrl_project_options INTERFACE -fsanitize=address,undefined)
endif()

if(GCRL_BUILD_EXAMPLES)
  add_subdirectory(examples)
endif()
if(GCRL_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
if(GCRL_BUILD_BENCHMARKS)
  add_subdirectory(benchmarks)
endif()
