add_executable(gcsl gcsl.cpp gcsl_pointmass_empty.cpp gcsl_pointmass_rooms.cpp gcsl_lunar.cpp gcsl_pusher.cpp
                    gcsl_door.cpp)
target_link_libraries(gcsl PRIVATE gcrl::gcrl gcrl_project_options)
add_executable(intrinsic intrinsic.cpp)
target_link_libraries(intrinsic PRIVATE gcrl::gcrl gcrl_project_options)
