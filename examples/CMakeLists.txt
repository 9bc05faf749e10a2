add_executable(gcsl gcsl.cpp)
target_link_libraries(gcsl PRIVATE gcrl::gcrl gcrl_project_options)
