# align_bench: issue 5 acceptance (50 simulated sessions without guess: success rate; 50
# other-site sessions: false accepts) and speed (coarse + fine for a 1M-point session against a
# 10M-point map region, beside plain GICP from identity and PCL FPFH +
# SampleConsensusPrerejective on the same data). `--quick`: 10 seeds, 2M-point map region.
if(TARGET mapkeep_align AND TARGET mapkeep_sim)
  mapkeep_add_executable(align_bench SOURCES align_bench.cpp DEPS mapkeep_align mapkeep_sim mapkeep_pcl)
  set_source_files_properties(align_bench.cpp PROPERTIES COMPILE_OPTIONS "-Wno-array-bounds;-Wno-stringop-overflow")
endif()
