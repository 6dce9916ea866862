#include "core/persistence/survival.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "core/common/semantic.h"

namespace mapkeep::persistence {
namespace {

constexpr double kNegInf = -std::numeric_limits<double>::infinity();

double LogAddExp(double a, double b) {
  if (a == kNegInf) return b;
  if (b == kNegInf) return a;
  const double m = std::max(a, b);
  return m + std::log1p(std::exp(-std::abs(a - b)));
}

// log(e^{-l a} - e^{-l b}) for 0 <= a <= b (b may be +inf).
double LogExpDiff(double lambda, double a, double b) {
  if (!(b > a)) return kNegInf;
  if (std::isinf(b)) return -lambda * a;
  return -lambda * a + std::log(-std::expm1(-lambda * (b - a)));
}

double LogP(double p) { return p > 0 ? std::log(p) : -1e300; }

}  // namespace

double SurvivalFunction(double t_s, const ClassPersistence& m) {
  t_s = std::max(0.0, t_s);
  return m.permanent_prior * std::exp(-m.permanent_lambda_per_s * t_s) +
         (1.0 - m.permanent_prior) * std::exp(-m.lambda_per_s * t_s);
}

double SurvivalPosterior(std::span<const Observation> obs, double appear_time_s,
                         double query_time_s, const ClassPersistence& m) {
  const size_t L = obs.size();
  if (L > 0) appear_time_s = std::min(appear_time_s, obs.front().time_s);
  if (L > 0) query_time_s = std::max(query_time_s, obs.back().time_s);
  if (L == 0) return SurvivalFunction(query_time_s - appear_time_s, m);
  // log P(z_i | X=1) and log P(z_i | X=0), with the per-observation overrides.
  auto log_alive = [&](const Observation& o) {
    const double pm = o.p_miss >= 0 ? o.p_miss : m.p_miss;
    return o.z ? LogP(1.0 - pm) : LogP(pm);
  };
  auto log_dead = [&](const Observation& o) {
    const double pf = o.p_false >= 0 ? o.p_false : m.p_false;
    return o.z ? LogP(pf) : LogP(1.0 - pf);
  };
  // log L_k for k = 0..L: prefix of alive terms, suffix of dead terms.
  std::vector<double> log_l(L + 1, 0.0);  // suffix sums first, then add the prefixes
  for (size_t k = L; k-- > 0;) log_l[k] = log_l[k + 1] + log_dead(obs[k]);
  double prefix = 0.0;
  for (size_t k = 1; k <= L; ++k) {
    prefix += log_alive(obs[k - 1]);
    log_l[k] += prefix;
  }
  const double tq = query_time_s - appear_time_s;
  const double comp_w[2] = {m.permanent_prior, 1.0 - m.permanent_prior};
  const double comp_l[2] = {m.permanent_lambda_per_s, m.lambda_per_s};
  double log_num = kNegInf, log_den = kNegInf;
  for (int c = 0; c < 2; ++c) {
    if (comp_w[c] <= 0) continue;
    const double lw = std::log(comp_w[c]);
    log_num = LogAddExp(log_num, lw + log_l[L] - comp_l[c] * tq);
    for (size_t k = 0; k <= L; ++k) {
      const double a = k == 0 ? 0.0 : obs[k - 1].time_s - appear_time_s;
      const double b = k == L ? std::numeric_limits<double>::infinity() : obs[k].time_s - appear_time_s;
      log_den = LogAddExp(log_den, lw + log_l[k] + LogExpDiff(comp_l[c], a, b));
    }
  }
  if (log_den == kNegInf) return 0.0;
  return std::clamp(std::exp(log_num - log_den), 0.0, 1.0);
}

double CollapsedPosterior(std::span<const Observation> obs, double appear_time_s,
                          double query_time_s, const ClassPersistence& m) {
  if (!obs.empty()) appear_time_s = std::min(appear_time_s, obs.front().time_s);
  double l1 = 0, l0 = 0;
  for (const Observation& o : obs) {  // eq. 8
    const double pm = o.p_miss >= 0 ? o.p_miss : m.p_miss;
    const double pf = o.p_false >= 0 ? o.p_false : m.p_false;
    l1 += o.z ? LogP(1.0 - pm) : LogP(pm);
    l0 += o.z ? LogP(pf) : LogP(1.0 - pf);
  }
  const double s = SurvivalFunction(query_time_s - appear_time_s, m);  // eq. 10
  const double a = l1 + LogP(s), b = l0 + LogP(1.0 - s);
  const double mx = std::max(a, b);
  return std::exp(a - mx) / (std::exp(a - mx) + std::exp(b - mx));
}

ClassPersistence DefaultClassPersistence(uint16_t c) {
  // Rates: a parked car stays hours to days, a bike about a day, a person minutes, a moving
  // object seconds; structure (everything else, e.g. low-confidence points of other classes)
  // years. pi: the share of objects of the class that never move in a site's life (cars
  // parked for good, bike racks, planters...). P_M 0.2 covers occlusion and sparse returns;
  // P_F 0.05 covers label noise and neighbouring surfaces. pi < 0.5 makes an object seen once
  // not static (posterior ~ pi at a horizon of months); pi > the same-object P_F (0.05,
  // PersistenceParams) makes one seen unmoved in two sessions static: posterior ~
  // pi (1-P_M) / (pi (1-P_M) + (1-pi) P_F) = 0.66 for vehicles (pi 0.1).
  constexpr double kDay = 86400.0;
  namespace s = semantic;
  ClassPersistence m;
  if (s::IsMovingClass(c)) {
    m.lambda_per_s = 1.0 / 60.0;
    m.permanent_prior = 0.0;
  } else if (c == s::kPerson || c == s::kBicyclist || c == s::kMotorcyclist) {
    m.lambda_per_s = 1.0 / 600.0;
    m.permanent_prior = 0.001;
  } else if (c == s::kCar || c == s::kTruck || c == s::kBus || c == s::kOtherVehicle ||
             c == s::kMotorcycle || c == s::kOnRails) {
    m.lambda_per_s = 1.0 / (3.0 * kDay);
    m.permanent_prior = 0.1;
  } else if (c == s::kBicycle) {
    m.lambda_per_s = 1.0 / (1.0 * kDay);
    m.permanent_prior = 0.1;
  } else if (c == s::kOtherObject) {
    m.lambda_per_s = 1.0 / (7.0 * kDay);
    m.permanent_prior = 0.2;
  } else {
    m.lambda_per_s = 1.0 / (365.0 * kDay);
    m.permanent_prior = 0.5;
  }
  return m;
}

}  // namespace mapkeep::persistence
