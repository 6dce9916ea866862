// mapkeep_bench: the evaluation engineer's benchmark sections (issue 3). Prints markdown.
//
//   mapkeep_bench [--quick] [--section eval|real|sim|all] [--preset block|campus|district]
//
// --quick: 1M-point evaluation, block world; default: 10M vs 10M, block and campus worlds.
// Other modules' benchmarks are separate *_bench executables (see CMakeLists.txt); scripts/bench
// runs them all and assembles the report.

#include <sys/resource.h>
#include <sys/utsname.h>
#include <unistd.h>

#include <cstring>
#include <fstream>
#include <functional>
#include <iostream>
#include <string>
#include <vector>

#include "core/common/allocator.h"
#include "core/common/cloud.h"
#include "tests/bench/baselines.h"

namespace mapkeep::bench {
void BenchEvalSpeed(bool quick, std::ostream& out);
void BenchRealData(const std::string& source_dir, std::ostream& out);
void BenchSimulated(bool quick, std::ostream& out, const std::string& preset_name,
                    const std::function<void(const std::string&, const PointCloud&, const PointCloud&,
                                             const ObservedRegion&)>& scale_sweep);
void BenchScaleSweep(const std::string& preset, const PointCloud& prior, const PointCloud& session,
                     const ObservedRegion& region, std::ostream& out);
}  // namespace mapkeep::bench

int main(int argc, char** argv) {
  mapkeep::TuneAllocator(argv);
  bool quick = false;
  std::string section = "all";
  std::vector<std::string> presets;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--quick") quick = true;
    else if (a == "--section" && i + 1 < argc) section = argv[++i];
    else if (a == "--preset" && i + 1 < argc) presets.push_back(argv[++i]);
    else {
      std::cerr << "usage: mapkeep_bench [--quick] [--section eval|real|sim|all] [--preset NAME]...\n";
      return 2;
    }
  }
  if (presets.empty()) presets = quick ? std::vector<std::string>{"block"} : std::vector<std::string>{"block", "campus"};
  using namespace mapkeep::bench;
  std::ostream& out = std::cout;
  out << "# mapkeep_bench (evaluation, baselines, scale sweep)" << (quick ? " --quick" : "") << "\n\n";
  utsname un{};
  uname(&un);
  std::ifstream mem("/proc/meminfo");
  std::string memline;
  std::getline(mem, memline);
  out << "Machine: " << un.sysname << " " << un.release << " " << un.machine << ", "
      << sysconf(_SC_NPROCESSORS_ONLN) << " cores, " << memline << ".\n";
  std::ifstream load("/proc/loadavg");
  std::string loadline;
  std::getline(load, loadline);
  out << "Load average at start: " << loadline << " (times are inflated when other work runs).\n\n";
  std::cout.flush();
  if (section == "all" || section == "eval") BenchEvalSpeed(quick, out), std::cout.flush();
  if (section == "all" || section == "real") BenchRealData(MAPKEEP_SOURCE_DIR, out), std::cout.flush();
  if (section == "all" || section == "sim") {
    for (size_t k = 0; k < presets.size(); ++k) {
      // The scale sweep runs on the first preset (the same session, larger maps).
      auto sweep = [&](const std::string& name, const mapkeep::PointCloud& prior,
                       const mapkeep::PointCloud& session, const ObservedRegion& region) {
        BenchScaleSweep(name, prior, session, region, out);
      };
      BenchSimulated(quick, out, presets[k], k == 0 ? std::function(sweep) : nullptr);
      std::cout.flush();
    }
  }
  rusage ru{};
  getrusage(RUSAGE_SELF, &ru);
  out << "Process peak RSS: " << ru.ru_maxrss / 1024 << " MB; user " << ru.ru_utime.tv_sec << " s, system "
      << ru.ru_stime.tv_sec << " s.\n";
  return 0;
}
