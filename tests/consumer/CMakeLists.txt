# A project outside the gcrl tree, built against an installed gcrl (scripts/test does this).
cmake_minimum_required(VERSION 3.20)
project(gcrl_consumer LANGUAGES CXX)
find_package(gcrl 0.1 REQUIRED)
add_executable(consumer main.cpp)
target_link_libraries(consumer PRIVATE gcrl::gcrl)
