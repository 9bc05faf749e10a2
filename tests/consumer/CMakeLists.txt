# A project outside the gcrl tree, built against an installed gcrl (scripts/test does this).
# C++ only on purpose: the hdf5 component enables C itself for CMake's FindHDF5.
cmake_minimum_required(VERSION 3.20)
project(gcrl_consumer LANGUAGES CXX)
find_package(gcrl 0.1 REQUIRED COMPONENTS hdf5)
add_executable(consumer main.cpp)
target_link_libraries(consumer PRIVATE gcrl::gcrl gcrl::hdf5)
