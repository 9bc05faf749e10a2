add_executable(gcsl gcsl.cpp)
target_link_libraries(gcsl PRIVATE gcrl::gcrl gcrl_project_options)
add_executable(intrinsic intrinsic.cpp)
target_link_libraries(intrinsic PRIVATE gcrl::gcrl gcrl_project_options)
