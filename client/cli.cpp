#include "client/cli.h"

#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <iostream>
#include <map>
#include <sstream>

namespace mapkeep::cli {
namespace {

std::multimap<std::string, SetupFn>& Registry() {
  static std::multimap<std::string, SetupFn> registry;
  return registry;
}

}  // namespace

Registration::Registration(const char* sort_key, SetupFn fn) {
  Registry().emplace(sort_key, std::move(fn));
}

void SetupAllCommands(CLI::App& app, Globals& g) {
  for (auto& [key, fn] : Registry()) fn(app, g);
}

void Exit(int code) {
  if (code == 0) throw CLI::Success();
  throw CLI::RuntimeError(code);
}

int PrintError(const Globals& g, const Status& status) {
  if (g.json) {
    nlohmann::json j;
    j["error"] = {{"code", StatusCodeName(status.code())}, {"message", status.message()}};
    PrintJson(j);
  } else {
    std::cerr << "mapkeep: error: " << status.message() << "\n";
  }
  return status.code() == StatusCode::kInvalidArgument ? 2 : 1;
}

void PrintJson(const nlohmann::json& j) {
  std::cout << j.dump(2, ' ', false, nlohmann::json::error_handler_t::replace) << std::endl;
}

std::string Table::ToString() const {
  std::vector<size_t> width(header_.size(), 0);
  auto grow = [&](const std::vector<std::string>& r) {
    if (width.size() < r.size()) width.resize(r.size(), 0);
    for (size_t i = 0; i < r.size(); ++i) width[i] = std::max(width[i], r[i].size());
  };
  grow(header_);
  for (const auto& r : rows_) grow(r);
  std::ostringstream os;
  auto line = [&](const std::vector<std::string>& r) {
    for (size_t i = 0; i < r.size(); ++i) {
      os << r[i];
      if (i + 1 < r.size()) os << std::string(width[i] - r[i].size() + 2, ' ');
    }
    os << "\n";
  };
  line(header_);
  for (const auto& r : rows_) line(r);
  return os.str();
}

void Table::Print() const { std::cout << ToString(); }

ProgressBar::ProgressBar(const Globals& g, std::string label)
    : enabled_(!g.json && !g.quiet && isatty(STDERR_FILENO)), label_(std::move(label)) {}

ProgressBar::~ProgressBar() { Finish(); }

void ProgressBar::Update(double fraction, const std::string& stage) {
  if (!enabled_ || finished_) return;
  const int permille = static_cast<int>(std::clamp(fraction, 0.0, 1.0) * 1000);
  if (permille == last_permille_ && stage == last_stage_) return;
  last_permille_ = permille;
  last_stage_ = stage;
  constexpr int kWidth = 30;
  const int filled = permille * kWidth / 1000;
  std::fprintf(stderr, "\r%s [%s%s] %5.1f%% %-24s", label_.c_str(), std::string(filled, '#').c_str(),
               std::string(kWidth - filled, '.').c_str(), permille / 10.0, stage.c_str());
  std::fflush(stderr);
}

void ProgressBar::Finish() {
  if (!enabled_ || finished_) return;
  finished_ = true;
  if (last_permille_ >= 0) std::fprintf(stderr, "\n");
}

std::string HumanCount(double n) {
  char buf[32];
  if (n >= 1e9) std::snprintf(buf, sizeof(buf), "%.2f G", n / 1e9);
  else if (n >= 1e6) std::snprintf(buf, sizeof(buf), "%.2f M", n / 1e6);
  else if (n >= 1e4) std::snprintf(buf, sizeof(buf), "%.1f k", n / 1e3);
  else std::snprintf(buf, sizeof(buf), "%.0f", n);
  return buf;
}

std::string HumanBytes(double b) {
  char buf[32];
  if (b >= 1e9) std::snprintf(buf, sizeof(buf), "%.2f GB", b / 1e9);
  else if (b >= 1e6) std::snprintf(buf, sizeof(buf), "%.1f MB", b / 1e6);
  else if (b >= 1e3) std::snprintf(buf, sizeof(buf), "%.1f kB", b / 1e3);
  else std::snprintf(buf, sizeof(buf), "%.0f B", b);
  return buf;
}

}  // namespace mapkeep::cli
