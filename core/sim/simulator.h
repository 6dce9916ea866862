#pragma once
// mapkeep's site simulator: procedural worlds with epochs months apart, a ray-casting LiDAR and
// the ground truth every quality figure of mapkeep is measured against.
//
// Frames: the map frame ("map") is the world's frame (z up, metres). A session has its own frame
// ("session") offset from the map by a known T_map_session; a scan is in the sensor frame
// ("scan"), x forward, z up, origin at the sensor. T_a_b maps points from b into a.
//
// Persistence truth (docs/ARCHITECTURE.md): objects of movable classes (semantic::IsMovableClass:
// vehicles, bikes, people, other objects) are
//   static       when present, unmoved, in every epoch of the world (even if class "car"),
//   quasi-static when they come, go or move between epochs,
//   dynamic      when they move within a session.
// Structural objects (ground, buildings, walls, fences, boards, vegetation, poles, signs,
// containers) are static in every epoch in which they exist; their changes between epochs
// (demolished, extended, boards, new structure) appear in the removed/added surfaces.
//
// Determinism: everything is a pure function of the seeds. Random numbers come from counter-based
// hashes (seed, scan, beam, column), never from a shared generator, so results are bit-identical
// across thread counts.
//
// Thread safety: all functions are reentrant; a const World may be used from many threads.

#include <array>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "core/common/cloud.h"
#include "core/common/status.h"
#include "core/common/transform.h"

namespace mapkeep::sim {

// ------------------------------------------------------------------------------------------
// World
// ------------------------------------------------------------------------------------------

enum class SitePreset {
  kBlock,     // 3x3 lots of 40 m (~120 m): tests
  kCampus,    // 6x6 lots of 80 m (~480 m)
  kDistrict,  // 24x24 lots of 80 m (~1.9 km): benchmarks
  /// An independent world family (core/sim/town.cpp, issue 21), written from another design
  /// than the lot grid: an irregular loop of streets of varying width with a curved side, a
  /// cross street, spurs (one ending in a cul-de-sac), parking bays and lots, multi-part
  /// vehicles, a lead car, standing people, trailers and containers (~300 m). For judging:
  /// its held-out seeds (core/sim/README.md) are never used for tuning.
  kTown,
};
const char* SitePresetName(SitePreset p);
/// "block" | "campus" | "district" | "town".
Result<SitePreset> ParseSitePreset(const std::string& name);

/// Persistence state of a point/object (the gt/states/*.bin values).
enum class State : uint8_t { kStatic = 0, kQuasiStatic = 1, kDynamic = 2 };
const char* StateName(State s);

enum class ObjectKind : uint8_t {
  kBuilding,        // 1-2 boxes (rectangle or L-shape), several heights
  kExtension,       // a box added to a building in a later epoch
  kWall,
  kFence,
  kTree,            // trunk cylinder + crown ellipsoid
  kBush,
  kPole,
  kSign,            // pole + plate
  kParkedCar,
  kParkedBike,
  kBin,             // rubbish bin / other object
  kBoards,          // construction boards covering a facade
  kContainer,       // container / kiosk appearing in a later epoch
  kPedestrian,      // moves within a session
  kMovingCar,       // moves within a session
  // ---- town preset (kTown) ----
  kTrailer,         // a parked trailer (body on wheels, drawbar), unmoved in every epoch
  kStandingPerson,  // stands still during one epoch's session (gone in the next)
  kLeadCar,         // drives ahead of the robot along the route at the robot's speed
};
const char* ObjectKindName(ObjectKind k);

enum class ShapeKind : uint8_t {
  kBox,        // oriented box: centre, half extents along the part's axes, yaw
  kCylinder,   // vertical cylinder: centre of its axis, half_size = (radius, radius, half height)
  kEllipsoid,  // axis-aligned (after yaw) ellipsoid: centre, semi-axes
};

/// One analytic solid of an object, in the object frame (origin on the ground at the object's
/// reference point, z up).
struct Part {
  ShapeKind shape = ShapeKind::kBox;
  uint16_t semantic_class = 0;             // SemanticKITTI id of the points on this part
  Eigen::Vector3d center_m = Eigen::Vector3d::Zero();
  Eigen::Vector3d half_size_m = Eigen::Vector3d::Ones();
  double yaw_rad = 0.0;                    // about the object's z axis
};

struct Object {
  uint32_t id = 0;                  // instance id (>= 1; 0 means "ground / none")
  ObjectKind kind = ObjectKind::kBuilding;
  uint16_t semantic_class = 0;      // main class (e.g. a tree's is vegetation, its trunk trunk)
  std::vector<Part> parts;
  Eigen::Vector3d size_m = Eigen::Vector3d::Zero();  // axis-aligned extent in the object frame
  /// Per epoch (size = World::num_epochs): whether the object exists, and its pose.
  std::vector<uint8_t> exists;
  std::vector<Isometry3d> T_map_object;
  /// Per epoch: persistence truth (meaningful where exists).
  std::vector<State> state;
  /// Moving objects (kPedestrian, kMovingCar): in epoch e the object goes back and forth along
  /// its x axis from T_map_object[e] over path_length_m at speed_mps (time = session time).
  double speed_mps = 0.0;
  double path_length_m = 0.0;
  /// Route-following motion (kLeadCar): when non-empty (one value per epoch), in epoch e the
  /// object drives along World::route_xy_m at speed_mps from arclength route_start_m[e] at
  /// session time 0 (heading along the route), instead of the back-and-forth model above.
  std::vector<double> route_start_m;
  std::string note;  // "demolished after epoch 0", "moved between epochs", ... (for humans)

  bool moving() const { return speed_mps > 0.0; }
  bool ExistsIn(int epoch) const {
    return epoch >= 0 && epoch < static_cast<int>(exists.size()) && exists[epoch] != 0;
  }
};

/// A structural change between epoch - 1 and epoch.
struct EpochChange {
  int epoch = 0;          // the change is visible from this epoch on (or only in it, see note)
  uint32_t object_id = 0;
  std::string what;       // "demolished", "extended", "boards", "boards removed", "new structure"
};

/// Ground: a heightfield on a regular grid, piecewise linear (two triangles per cell, split along
/// the (0,0)-(1,1) diagonal), exactly what the ray caster intersects. It covers the site plus a
/// margin; rays beyond it hit nothing. Its semantic class comes from the road layout.
struct Heightfield {
  Eigen::Vector2d origin_m = Eigen::Vector2d::Zero();  // map xy of vertex (0, 0)
  double cell_m = 2.0;
  int nx = 0, ny = 0;                                    // vertices per axis
  std::vector<float> height_m;                           // nx * ny, row-major (y major)
  /// Height at map (x, y) on the triangulated surface; clamped to the grid outside it.
  double HeightAt(double x, double y) const;
};

struct WorldParams {
  SitePreset preset = SitePreset::kBlock;
  uint64_t seed = 1;
  int num_epochs = 3;
  double days_between_epochs = 90.0;       // only stamps session start times
  /// Map xy of the site centre. A "different site" for no-overlap tests uses a far origin.
  Eigen::Vector2d origin_xy_m = Eigen::Vector2d::Zero();
  double relief_amplitude_m = 1.5;         // ground relief (sum of smooth waves)
  double ground_margin_m = 10.0;           // ground beyond the outer lots (then nothing)
  // ---- population (per lot / per 100 m of road; 0..1 shares) ----
  double parked_car_density = 1.0;         // scales the number of parking slots used
  double permanent_car_share = 0.25;       // parked vehicles present unmoved in every epoch
  double moved_car_share = 0.25;           // of the other parked cars: same car, moved spot
  int pedestrians_per_epoch = -1;          // -1 = preset default
  int moving_cars_per_epoch = -1;          // -1 = preset default
  bool structural_changes = true;          // demolish / extend / boards / new structure
  // ---- town preset only ----
  /// Path length (m) of the sessions the town's planned epoch starts are laid out for: epoch e
  /// starts (1 - overlap_e) * this after epoch e - 1, overlap_e drawn in [0.3, 0.6], so that a
  /// session of this length revisits 30-60 % of the previous epoch's path. Longer or shorter
  /// sessions get a larger or smaller overlap.
  double planned_session_m = 120.0;
};

/// A street of the town preset: a straight piece of centre line with its cross-section.
struct Street {
  Eigen::Vector2d a_m = Eigen::Vector2d::Zero(), b_m = Eigen::Vector2d::Zero();  // map xy
  double lanes_half_width_m = 3.5;  // carriageway (both lanes) / 2
  double parking_left_m = 0.0;      // parking lane width left of a->b (0 = none)
  double parking_right_m = 0.0;
  double sidewalk_m = 2.5;
};

/// A paved area of the town preset: a parking lot (oriented rectangle, class parking) or a
/// turning circle (disc, class road, with a sidewalk ring).
struct PavedArea {
  bool disc = false;
  Eigen::Vector2d center_m = Eigen::Vector2d::Zero();
  Eigen::Vector2d half_m = Eigen::Vector2d::Zero();  // rectangle half sizes / (radius, -)
  double yaw_rad = 0.0;
  double sidewalk_m = 0.0;
};

struct World {
  WorldParams params;
  int num_epochs = 0;
  double lot_size_m = 40.0;
  int lots_per_side = 3;
  double road_width_m = 12.0;          // 2 lanes + 2 parking lanes (2.2 m each side)
  double sidewalk_width_m = 3.0;
  Eigen::AlignedBox2d extent_m;            // map frame
  Heightfield ground;
  std::vector<Object> objects;             // index != id; use FindObject
  std::vector<EpochChange> changes;
  /// The robots' route: a closed polyline along road centre lines (map xy), used by the default
  /// trajectories.
  std::vector<Eigen::Vector2d> route_xy_m;
  /// Town preset: the streets (ground classes come from them) and paved areas; empty for the
  /// lot-grid presets.
  std::vector<Street> streets;
  std::vector<PavedArea> paved;
  /// Planned session start (route arclength, m) per epoch; empty = SessionParams' automatic
  /// placement. SimulateSession uses it when route_start_m < 0 (the town's lead cars start
  /// relative to it).
  std::vector<double> epoch_route_start_m;

  double GroundHeight(double x, double y) const { return ground.HeightAt(x, y); }
  /// road / parking / sidewalk / terrain from the layout.
  uint16_t GroundClass(double x, double y) const;
  const Object* FindObject(uint32_t id) const;
  /// The object's pose at session time t_s of `epoch` (moving objects move and follow the
  /// ground; others return T_map_object[epoch]).
  Isometry3d ObjectPose(const Object& o, int epoch, double t_s) const;
};

/// Builds a world (deterministic by params.seed). Fails on num_epochs < 1 or bad shares.
Result<World> GenerateWorld(const WorldParams& params);

/// Params of a different site for no-overlap tests: same preset, another seed, an origin 20 km
/// away (so no scan of it can overlap `params`' site under any small guess).
WorldParams DifferentSiteParams(const WorldParams& params);

// ------------------------------------------------------------------------------------------
// LiDAR and sessions
// ------------------------------------------------------------------------------------------

struct LidarParams {
  int beams = 32;                        // 16 | 32 | 64 | 128
  /// Explicit beam elevations (deg, one per beam, any order): non-uniform vertical spacing like
  /// real sensors (denser near the horizon). Empty = `beams` spread evenly over the fov.
  std::vector<double> elevation_deg;
  double fov_up_deg = 0.0;               // 0 and 0: preset for the beam count
  double fov_down_deg = 0.0;             //   (16: +-15, 32: +15/-25, 64: +2/-24.8, 128: +-22.5)
  double azimuth_resolution_deg = 0.4;   // columns = 360 / resolution
  double min_range_m = 1.0;
  double max_range_m = 80.0;
  double range_noise_sigma_m = 0.02;     // Gaussian, along the ray
  double dropout = 0.02;                 // share of returns dropped at random
  double mount_height_m = 1.8;           // sensor above the ground under the vehicle
  /// Effective fov (resolves the 0/0 preset; the table's extremes when elevation_deg is set).
  double FovUpDeg() const;
  double FovDownDeg() const;
  int Columns() const;
  /// Beam elevations (rad) in beam order: the table, or the even spread over the fov.
  std::vector<double> BeamElevationsRad() const;
};

/// Sensor models: "uniform16|32|64|128" (even spacing, the presets above; "uniform32" is the
/// default LidarParams{}), "vlp16", "vlp32c" (Velodyne VLP-32C-like table: -25..+15 deg, 1/3 deg
/// near the horizon), "hdl64e" (HDL-64E-like: +2..-8.3 deg at ~1/3 deg, -8.8..-24.3 at 1/2 deg),
/// "os128" (128 beams +-22.5 deg, denser within +-5 deg). Fails on an unknown name.
Result<LidarParams> LidarPreset(const std::string& name);

struct SessionParams {
  int epoch = 0;
  uint64_t seed = 1;                     // sensor noise, labels, offsets (the world has its own)
  std::string robot = "sim-robot";
  int num_scans = 30;
  double scan_spacing_m = 2.0;           // arclength between scans along the route
  double speed_mps = 5.0;                // session time = arclength / speed
  /// Where on the route the session starts (arclength in m); < 0: automatic, epoch e starts at
  /// e * path_length * (1 - overlap_with_previous), so each epoch revisits part of the previous
  /// epoch's area and leaves part of it unseen.
  double route_start_m = -1.0;
  double overlap_with_previous = 0.5;
  bool reverse = false;                  // drive the route the other way
  // ---- odometry drift (applied to the written T_session_scan; the truth is kept too) ----
  double drift_translation_per_m = 0.0;  // sigma of the per-metre translation random walk
  double drift_yaw_deg_per_m = 0.0;      // sigma of the per-metre yaw random walk
  // ---- the session frame: T_map_session = shift by U(+-shift_max_m) and yaw U(+-yaw_max_deg),
  //      composed with the first true sensor pose (the session starts near its origin) ----
  bool session_frame_at_start = true;    // false: T_map_session = offsets only
  double session_yaw_max_deg = 180.0;
  double session_shift_max_m = 5.0;
  // ---- initial guess written to session.json (T_map_session + noise) ----
  bool write_initial_guess = true;
  double guess_translation_sigma_m = 1.0;
  double guess_yaw_sigma_deg = 3.0;
  // ---- labels like a segmentation network's ----
  double label_noise = 0.02;             // share of points given a random other class
  double object_confusion = 0.05;        // share of objects whose points all get a wrong class
  bool label_moving_classes = false;     // true: moving objects labelled moving-car/-person
  int num_threads = 0;                   // 0 = hardware concurrency (result independent of it)
};

struct SimSession {
  int epoch = 0;
  std::string robot;
  std::string started_at;                      // ISO-8601 (epoch * days_between_epochs)
  /// Scans in the sensor frame: intensity, label (noisy), instance (true), confidence.
  std::vector<PointCloud> scans;
  /// Per scan, per point: State values (0 static, 1 quasi-static, 2 dynamic).
  std::vector<std::vector<uint8_t>> states;
  /// Per scan, per point: the true SemanticKITTI class.
  std::vector<std::vector<uint16_t>> true_labels;
  std::vector<Isometry3d> T_session_scan;       // as written (with odometry drift)
  std::vector<Isometry3d> T_session_scan_true;  // without drift
  std::vector<double> times_s;                  // since started_at
  Isometry3d T_map_session = Isometry3d::Identity();  // the truth
  std::optional<Isometry3d> initial_guess;            // T_map_session guess (noisy)
  LidarParams lidar;
  SessionParams params;

  size_t num_points() const;
  /// True sensor positions in the map frame (for observability).
  std::vector<Eigen::Vector3d> SensorPositionsMap() const;
};

/// Simulates one session of `params.epoch` along the world's route.
Result<SimSession> SimulateSession(const World& world, const SessionParams& params,
                                   const LidarParams& lidar = {});

/// All points of a session in the map frame (true poses), with label/instance/confidence and
/// the state in `states_out` (if non-null).
PointCloud SessionCloudMap(const SimSession& session, std::vector<uint8_t>* states_out = nullptr);

// ------------------------------------------------------------------------------------------
// Ground truth
// ------------------------------------------------------------------------------------------

/// A sampled surface: points (map frame) with label (true class) and instance (object id, 0 for
/// ground); `observable` per point (1 = some ray of the given sessions could hit it).
struct SurfaceSamples {
  PointCloud cloud;
  std::vector<uint8_t> observable;
};

struct SurfaceParams {
  double spacing_m = 0.1;          // sample spacing on every surface
  /// Observability: a sample is observable when it is within [min, max] range and the vertical
  /// FOV of some sensor position of the sessions and the segment to it is free (ray cast in the
  /// epoch's scene including quasi-static objects; beams are treated as continuous).
  int max_positions = 16;          // scan positions used (evenly subsampled)
  double los_tolerance_m = 0.05;   // a hit this close before the sample still sees it
  int num_threads = 0;
};

/// The epoch's true static surface: ground and every object whose state is static in `epoch`,
/// sampled on all faces, without samples inside another static solid or under the ground.
/// Observability is computed against `sessions` (all flags 0 when none are given).
SurfaceSamples StaticSurface(const World& world, int epoch, const SurfaceParams& params,
                             const std::vector<const SimSession*>& sessions = {});

/// Per point (map frame): 1 when some sensor position of `sessions` could see that place in
/// `epoch`'s scene — within range and vertical FOV and the segment to it free (continuous
/// beams, as StaticSurface's `observable`; the point itself need not be a surface of `epoch`);
/// 2 when none could but one's segment first meets an object of `exposed_by` (ids; e.g. the
/// objects removed after `epoch`, whose removal exposes the place); 0 otherwise.
std::vector<uint8_t> VisibleFrom(const World& world, int epoch, const std::vector<Eigen::Vector3f>& points,
                                 const SurfaceParams& params, const std::vector<const SimSession*>& sessions,
                                 std::vector<uint32_t> exposed_by = {});

/// Surface removed and added between epoch_before and epoch_after: static-surface samples of
/// one epoch farther than `tolerance_m` (0 = 2 * spacing) from the other epoch's static surface.
struct SurfaceChange {
  PointCloud removed;  // samples of epoch_before's surface (label, instance)
  PointCloud added;    // samples of epoch_after's surface
};
SurfaceChange ChangedSurface(const World& world, int epoch_before, int epoch_after,
                             const SurfaceParams& params, double tolerance_m = 0.0);

/// gt/objects.json text: {"format": "mapkeep-sim-objects/1", "num_epochs": K, "objects": [{"id",
/// "kind", "class", "class_name", "exists": [..], "state": [..], "poses": [[16 numbers]...],
/// "size_m": [..], "speed_mps", "note"}], "changes": [...]} (hand-written, no json library).
std::string ObjectsJson(const World& world);

struct WriteParams {
  SurfaceParams surface;          // for gt/static_map.ply and the changed surfaces
  bool write_static_map = true;
  bool write_changed_surfaces = true;  // gt/removed_surface.ply, gt/added_surface.ply (epoch>0)
};

/// Writes `dir` as a session directory (io::WriteSession: session.json with the initial guess,
/// poses.txt (drifted), times.txt, scans/, labels/ (noisy), scores/) plus gt/:
///   gt/states/NNNNNN.bin     uint8 per point (State)
///   gt/instances/NNNNNN.bin  uint32 per point (object id, 0 = ground)
///   gt/labels/NNNNNN.label   uint32 per point, the true class
///   gt/T_map_session.txt     one KITTI 3x4 line
///   gt/poses_true.txt        true T_session_scan, KITTI lines
///   gt/static_map.ply        label, instance, observable (uchar)
///   gt/objects.json          ObjectsJson(world)
///   gt/removed_surface.ply, gt/added_surface.ply  relative to epoch - 1 (when epoch > 0)
Status WriteSimulatedSession(const std::string& dir, const World& world,
                             const SimSession& session, const WriteParams& params = {});

// ------------------------------------------------------------------------------------------
// Ray casting (exposed for tests and observability studies)
// ------------------------------------------------------------------------------------------

namespace internal {
struct SceneAccess;
}

struct RayHit {
  double range_m = 0.0;
  Eigen::Vector3d normal = Eigen::Vector3d::UnitZ();
  uint32_t instance = 0;       // object id, 0 = ground
  uint16_t semantic_class = 0;
};

/// The static-by-session scene of one epoch (ground + every non-moving object existing in it),
/// with a 2-D uniform grid over the objects. Immutable after construction; thread-safe queries.
class EpochScene {
 public:
  EpochScene(const World& world, int epoch, bool static_state_only = false);
  ~EpochScene();
  EpochScene(EpochScene&&) noexcept;
  EpochScene& operator=(EpochScene&&) noexcept;
  /// First hit of the ray origin + t * dir (dir unit) with t in (0, max_range_m].
  std::optional<RayHit> Cast(const Eigen::Vector3d& origin, const Eigen::Vector3d& dir,
                             double max_range_m) const;
  /// True when the point lies inside one of the scene's solids (not the ground).
  bool InsideSolid(const Eigen::Vector3d& p, uint32_t ignore_instance = 0) const;

 private:
  friend struct internal::SceneAccess;
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace mapkeep::sim
