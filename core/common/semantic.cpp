#include "core/common/semantic.h"

#include <algorithm>
#include <array>

namespace mapkeep::semantic {
namespace {

struct Entry {
  uint16_t id;
  const char* name;
};

constexpr std::array<Entry, 34> kTable = {{
    {kUnlabeled, "unlabeled"},     {kOutlier, "outlier"},
    {kCar, "car"},                 {kBicycle, "bicycle"},
    {kBus, "bus"},                 {kMotorcycle, "motorcycle"},
    {kOnRails, "on-rails"},        {kTruck, "truck"},
    {kOtherVehicle, "other-vehicle"}, {kPerson, "person"},
    {kBicyclist, "bicyclist"},     {kMotorcyclist, "motorcyclist"},
    {kRoad, "road"},               {kParking, "parking"},
    {kSidewalk, "sidewalk"},       {kOtherGround, "other-ground"},
    {kBuilding, "building"},       {kFence, "fence"},
    {kOtherStructure, "other-structure"}, {kLaneMarking, "lane-marking"},
    {kVegetation, "vegetation"},   {kTrunk, "trunk"},
    {kTerrain, "terrain"},         {kPole, "pole"},
    {kTrafficSign, "traffic-sign"}, {kOtherObject, "other-object"},
    {kMovingCar, "moving-car"},    {kMovingBicyclist, "moving-bicyclist"},
    {kMovingPerson, "moving-person"}, {kMovingMotorcyclist, "moving-motorcyclist"},
    {kMovingOnRails, "moving-on-rails"}, {kMovingBus, "moving-bus"},
    {kMovingTruck, "moving-truck"}, {kMovingOtherVehicle, "moving-other-vehicle"},
}};

constexpr std::array<uint16_t, kTable.size()> MakeIds() {
  std::array<uint16_t, kTable.size()> ids{};
  for (size_t i = 0; i < kTable.size(); ++i) ids[i] = kTable[i].id;
  return ids;
}
constexpr auto kIds = MakeIds();

}  // namespace

const char* ClassName(uint16_t id) {
  for (const auto& e : kTable)
    if (e.id == id) return e.name;
  return "unknown";
}

bool IsKnownClass(uint16_t id) {
  return std::any_of(kTable.begin(), kTable.end(), [&](const Entry& e) { return e.id == id; });
}

std::span<const uint16_t> AllClasses() { return kIds; }

bool IsMovableClass(uint16_t id) {
  switch (id) {
    case kCar: case kBicycle: case kBus: case kMotorcycle: case kOnRails: case kTruck:
    case kOtherVehicle: case kPerson: case kBicyclist: case kMotorcyclist: case kOtherObject:
      return true;
    default:
      return IsMovingClass(id);
  }
}

bool IsGroundClass(uint16_t id) {
  return id == kRoad || id == kParking || id == kSidewalk || id == kOtherGround ||
         id == kTerrain || id == kLaneMarking;
}

uint16_t StaticCounterpart(uint16_t id) {
  switch (id) {
    case kMovingCar: return kCar;
    case kMovingBicyclist: return kBicyclist;
    case kMovingPerson: return kPerson;
    case kMovingMotorcyclist: return kMotorcyclist;
    case kMovingOnRails: return kOnRails;
    case kMovingBus: return kBus;
    case kMovingTruck: return kTruck;
    case kMovingOtherVehicle: return kOtherVehicle;
    default: return id;
  }
}

}  // namespace mapkeep::semantic
