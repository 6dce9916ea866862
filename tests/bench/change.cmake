# change_bench: issue 7 acceptance (campus epoch 0 -> 1: lifelong-map quality of mapkeep voxel /
# image detectors beside union, replace, LT-mapper-like set difference and PCL's octree change
# detector; MapEval table) and speed (voxel vs image vs PCL octree on two synthetic 10M-point
# maps; the whole process with per-stage times and peak RSS).
if(TARGET mapkeep_pipeline AND TARGET mapkeep_sim AND TARGET mapkeep_eval AND TARGET mapkeep_bench_baselines)
  mapkeep_add_executable(change_bench SOURCES change_bench.cpp
    DEPS mapkeep_pipeline mapkeep_sim mapkeep_eval mapkeep_bench_baselines)
endif()
