#pragma once
// SemanticKITTI class ids (the ecosystem's convention; label files store class = v & 0xFFFF).

#include <cstdint>
#include <span>

namespace mapkeep::semantic {

inline constexpr uint16_t kUnlabeled = 0;
inline constexpr uint16_t kOutlier = 1;
inline constexpr uint16_t kCar = 10;
inline constexpr uint16_t kBicycle = 11;
inline constexpr uint16_t kBus = 13;
inline constexpr uint16_t kMotorcycle = 15;
inline constexpr uint16_t kOnRails = 16;
inline constexpr uint16_t kTruck = 18;
inline constexpr uint16_t kOtherVehicle = 20;
inline constexpr uint16_t kPerson = 30;
inline constexpr uint16_t kBicyclist = 31;
inline constexpr uint16_t kMotorcyclist = 32;
inline constexpr uint16_t kRoad = 40;
inline constexpr uint16_t kParking = 44;
inline constexpr uint16_t kSidewalk = 48;
inline constexpr uint16_t kOtherGround = 49;
inline constexpr uint16_t kBuilding = 50;
inline constexpr uint16_t kFence = 51;
inline constexpr uint16_t kOtherStructure = 52;
inline constexpr uint16_t kLaneMarking = 60;
inline constexpr uint16_t kVegetation = 70;
inline constexpr uint16_t kTrunk = 71;
inline constexpr uint16_t kTerrain = 72;
inline constexpr uint16_t kPole = 80;
inline constexpr uint16_t kTrafficSign = 81;
inline constexpr uint16_t kOtherObject = 99;
inline constexpr uint16_t kMovingCar = 252;
inline constexpr uint16_t kMovingBicyclist = 253;
inline constexpr uint16_t kMovingPerson = 254;
inline constexpr uint16_t kMovingMotorcyclist = 255;
inline constexpr uint16_t kMovingOnRails = 256;
inline constexpr uint16_t kMovingBus = 257;
inline constexpr uint16_t kMovingTruck = 258;
inline constexpr uint16_t kMovingOtherVehicle = 259;

/// "car", "building", ...; "unknown" for ids outside the table.
const char* ClassName(uint16_t id);
/// True for ids in the SemanticKITTI table.
bool IsKnownClass(uint16_t id);
/// All ids of the table, ascending.
std::span<const uint16_t> AllClasses();
/// The moving-* classes (252..259).
inline constexpr bool IsMovingClass(uint16_t id) { return id >= 252 && id <= 259; }
/// Classes whose objects can be quasi-static: vehicles, bikes, people, other objects, and the
/// moving classes (the default persistence candidates of ProbPer-LiLo).
bool IsMovableClass(uint16_t id);
/// Ground classes (road, parking, sidewalk, other-ground, terrain, lane-marking).
bool IsGroundClass(uint16_t id);
/// Moving class -> its static counterpart (moving-car -> car); other ids unchanged.
uint16_t StaticCounterpart(uint16_t id);

}  // namespace mapkeep::semantic
