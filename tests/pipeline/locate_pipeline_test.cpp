// The align stage of the pipeline without any guess (issue 9 wired into issue 7's pipeline): a
// session of scans that starts anywhere on a simulated block site, its frame turned by any
// yaw, written as a session directory without initial_guess, is located by place recognition
// and then aligned; a single-map session is not located (no scans) and says so.

#include <cstdio>
#include <filesystem>

#include <unistd.h>

#include <gtest/gtest.h>

#include "core/common/transform.h"
#include "core/common/voxel_hash.h"
#include "core/pipeline/process.h"
#include "core/sim/simulator.h"
#include "tests/place/block_site.h"

namespace mapkeep::pipeline {
namespace {

namespace fs = std::filesystem;

using Site = testing::BlockSite;

class LocatePipeline : public ::testing::Test {
 protected:
  static void SetUpTestSuite() { site_ = new Site(testing::MakeBlockSite(3)); }
  static void TearDownTestSuite() {
    delete site_;
    site_ = nullptr;
  }
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("mapkeep_locate_pipeline_" + std::to_string(::getpid()));
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  static Site* site_;
  fs::path dir_;
};
Site* LocatePipeline::site_ = nullptr;

TEST_F(LocatePipeline, SessionWithoutGuessIsLocatedThenAligned) {
  const Site& site = *site_;
  const MapInput prior = MapInputFromCloud(site.map, "prior");
  auto session = sim::SimulateSession(site.world, testing::NoGuessSession(211, 81.0), testing::SessionLidar());
  ASSERT_TRUE(session.ok()) << session.status().ToString();
  // The truth is far from identity, so the unguided alignment has work to do.
  ASSERT_GT(TranslationError(session->T_map_session, Isometry3d::Identity()) +
                RotationErrorDeg(session->T_map_session, Isometry3d::Identity()),
            5.0);
  const std::string sdir = (dir_ / "session").string();
  ASSERT_TRUE(sim::WriteSimulatedSession(sdir, site.world, *session).ok());
  auto in = LoadMapInput(sdir);
  ASSERT_TRUE(in.ok()) << in.status().ToString();
  ASSERT_FALSE(in->initial_guess.has_value());

  // The scans split back into the sensor frame are the scans that were written.
  const auto scans = SensorFrameScans(*in);
  ASSERT_EQ(scans.size(), session->scans.size());
  size_t points = 0;
  for (const auto& s : scans) points += s.size();
  EXPECT_EQ(points, in->cloud.size());

  auto placed = [&](const Result<align::AlignResult>& a) {
    ASSERT_TRUE(a.ok()) << a.status().ToString();
    ASSERT_TRUE(a->accepted) << a->rejection_reason;
    EXPECT_LT(TranslationError(a->T_map_session, session->T_map_session), 0.2);
    EXPECT_LT(RotationErrorDeg(a->T_map_session, session->T_map_session), 1.0);
  };
  // No place database at hand: the global coarse search goes first and places the session, so
  // no database is built and place recognition is not tried.
  {
    ProcessParams params;
    LocateSummary loc;
    auto a = AlignStage(prior, *in, params, &loc);
    placed(a);
    EXPECT_FALSE(loc.tried);
    EXPECT_NE(loc.note.find("coarse search placed"), std::string::npos) << loc.note;
    EXPECT_EQ(a->path.rfind("coarse", 0), 0u) << a->path;
  }
  // The coarse search refused (no hypothesis can reach the inlier count): place recognition
  // builds the database, locates the session, and GICP from the located pose places it.
  {
    ProcessParams params;
    params.align.coarse.min_inliers = 1000000;
    LocateSummary loc;
    auto a = AlignStage(prior, *in, params, &loc);
    placed(a);
    EXPECT_TRUE(loc.tried);
    EXPECT_TRUE(loc.accepted) << loc.note;
    EXPECT_GT(loc.places, 20u);
    EXPECT_EQ(a->path, "guess");
  }
  // A database at hand (the store's): place recognition goes first.
  {
    ProcessParams params;
    const place::PlaceDatabase db = place::PlaceDatabase::Build(prior.cloud, params.place_db_params);
    params.place_db = &db;
    LocateSummary loc;
    auto a = AlignStage(prior, *in, params, &loc);
    placed(a);
    EXPECT_TRUE(loc.tried);
    EXPECT_TRUE(loc.accepted) << loc.note;
    EXPECT_EQ(a->path, "guess");
  }
}

TEST_F(LocatePipeline, SingleMapSessionIsNotLocated) {
  // A single-map session (no scans) cannot be located; with the coarse search off nothing else
  // runs, and the summary says why. A coarse copy of the map keeps this cheap.
  const PointCloud coarse = VoxelDownsample(site_->map, 1.0f);
  const MapInput prior = MapInputFromCloud(coarse, "prior");
  const MapInput single = MapInputFromCloud(coarse, "single");
  LocateSummary loc;
  ProcessParams params;
  params.align.coarse_if_guess_fails = false;
  auto a = AlignStage(prior, single, params, &loc);
  ASSERT_TRUE(a.ok());
  EXPECT_FALSE(loc.tried);
  EXPECT_NE(loc.note.find("single map"), std::string::npos) << loc.note;
  // With place recognition off, the summary stays empty.
  params.locate_if_no_guess = false;
  LocateSummary off;
  ASSERT_TRUE(AlignStage(prior, single, params, &off).ok());
  EXPECT_FALSE(off.tried);
  EXPECT_TRUE(off.note.empty());
}

}  // namespace
}  // namespace mapkeep::pipeline
