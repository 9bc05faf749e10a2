find_package(benchmark REQUIRED)

function(gcrl_benchmark name)
  add_executable(${name} ${ARGN})
  target_link_libraries(${name} PRIVATE gcrl::gcrl gcrl_project_options benchmark::benchmark_main)
endfunction()

gcrl_benchmark(bench_gemm bench_gemm.cpp)
gcrl_benchmark(bench_env bench_env.cpp)
gcrl_benchmark(bench_env_manipulation bench_env_manipulation.cpp)
gcrl_benchmark(bench_env_lunar bench_env_lunar.cpp)
gcrl_benchmark(bench_mlp_policy bench_mlp_policy.cpp)
