find_package(doctest REQUIRED)

# doctest's runner, compiled once for every test binary.
add_library(gcrl_doctest_main STATIC main.cpp)
target_link_libraries(gcrl_doctest_main PUBLIC doctest::doctest PRIVATE gcrl_project_options)

# One binary per folder keeps rebuilds small; each is a CTest test.
function(gcrl_test_binary name)
  add_executable(${name} ${ARGN})
  target_link_libraries(${name} PRIVATE gcrl::gcrl gcrl_project_options gcrl_doctest_main)
  if(GCRL_CHECKED_TESTS)
    # After CMAKE_BUILD_TYPE's flags on the command line, so these win.
    target_compile_options(${name} PRIVATE -O1 -UNDEBUG)
    if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU" AND CMAKE_CXX_COMPILER_VERSION VERSION_LESS 13)
      # At -O1 GCC 12's false positive in its AVX-512 intrinsics (bug 105593, see the top
      # CMakeLists.txt) is reported as -Wuninitialized, about fifty times per build.
      target_compile_options(${name} PRIVATE -Wno-uninitialized)
    endif()
  endif()
  add_test(NAME ${name} COMMAND ${name})
endfunction()

gcrl_test_binary(test_nn nn/test_layers.cpp nn/test_optimizers.cpp nn/test_gemm.cpp
                 nn/test_golden_pytorch.cpp nn/test_vicreg.cpp nn/test_fusion.cpp nn/test_lr_schedule.cpp
                 nn/test_attention.cpp nn/test_transformer_layers.cpp nn/test_transformer_blocks.cpp
                 nn/test_gated_fusion.cpp nn/test_length_groups.cpp)
target_compile_definitions(test_nn PRIVATE GCRL_FIXTURE_DIR="${CMAKE_CURRENT_SOURCE_DIR}/fixtures")
gcrl_test_binary(test_core core/test_core.cpp)
# Its own binary: glibc's allocator settings are process-wide.
gcrl_test_binary(test_retained_heap core/test_retained_heap.cpp)
# Reading and writing files (checkpoints, run curves), where malformed input meets the parsers.
gcrl_test_binary(test_io nn/test_checkpoint.cpp algo/test_csv_file.cpp)
gcrl_test_binary(test_env env/test_point_mass.cpp env/test_discretized.cpp
                 env/test_lunar_lander.cpp env/test_pusher.cpp env/test_door.cpp
                 env/test_grid_world.cpp env/test_locomotion.cpp)
gcrl_test_binary(test_policy policy/test_transformer_policy.cpp policy/test_transformer_gcsl.cpp
                 policy/test_transformer_policy_golden.cpp)
target_compile_definitions(test_policy PRIVATE GCRL_FIXTURE_DIR="${CMAKE_CURRENT_SOURCE_DIR}/fixtures")
gcrl_test_binary(test_algo algo/test_buffer_and_relabelling.cpp algo/test_gcsl.cpp
                 algo/test_ppo.cpp algo/test_intrinsic.cpp algo/test_collapse.cpp algo/test_sac.cpp)

# Offline datasets: the dataset type and normalised scores always; the D4RL HDF5 files with
# the gcrl::hdf5 component (GCRL_WITH_HDF5), where malformed files meet the reader.
gcrl_test_binary(test_data data/test_datasets.cpp)
target_compile_definitions(test_data PRIVATE GCRL_FIXTURE_DIR="${CMAKE_CURRENT_SOURCE_DIR}/fixtures")
if(GCRL_WITH_HDF5)
  target_link_libraries(test_data PRIVATE gcrl::hdf5)
  target_compile_definitions(test_data PRIVATE GCRL_TEST_HDF5=1)
endif()

# Its own binary: EIGEN_RUNTIME_NO_MALLOC and the counting operator new must cover every TU in it.
gcrl_test_binary(test_no_allocation nn/counting_allocator.cpp nn/test_no_allocation.cpp
                 nn/test_no_allocation_blocks.cpp nn/test_no_allocation_fusion.cpp
                 nn/test_no_allocation_policy.cpp)
target_compile_definitions(test_no_allocation PRIVATE EIGEN_RUNTIME_NO_MALLOC)

# The suites CI also runs under the sanitizers (GCRL_SANITIZE=1 scripts/test): the arena and
# the file parsers (checkpoints, datasets), cheap to compile instrumented. The other suites
# compile about three times slower instrumented than in Release, two minutes and more of CI's
# fifteen for the environments alone; GCRL_SANITIZE=full runs them all.
set_tests_properties(test_core test_io test_data PROPERTIES LABELS sanitized)

if(GCRL_BUILD_EXAMPLES)
  add_test(NAME test_gcsl_cli COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/examples/test_gcsl_cli.sh $<TARGET_FILE:gcsl>)
  add_test(NAME test_sac_cli COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/examples/test_sac_cli.sh $<TARGET_FILE:sac>)
  if(TARGET make_dataset)
    add_test(NAME test_make_dataset_cli
             COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/examples/test_make_dataset_cli.sh $<TARGET_FILE:make_dataset>)
  endif()
  add_test(NAME test_intrinsic_cli
           COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/examples/test_intrinsic_cli.sh $<TARGET_FILE:intrinsic>)
endif()
