#include "core/persistence/survival.h"

#include <algorithm>
#include <cmath>
#include <random>

#include <gtest/gtest.h>

#include "core/common/semantic.h"

namespace mapkeep::persistence {
namespace {

constexpr double kDay = 86400.0;

// The defining integrals of eq. 1-2 done by quadrature over the unknown death time T:
// P(Z, X_tq = 1) = int_{tq}^inf f_T(T) P(Z | T) dT,  P(Z) = int_0^inf f_T(T) P(Z | T) dT,
// with P(Z | T) = prod_i P(z_i | X_{t_i} = [t_i <= T]) evaluated directly at every sample.
double BruteForcePosterior(const std::vector<Observation>& obs, double tq, const ClassPersistence& m) {
  auto density = [&](double T) {
    return m.permanent_prior * m.permanent_lambda_per_s * std::exp(-m.permanent_lambda_per_s * T) +
           (1 - m.permanent_prior) * m.lambda_per_s * std::exp(-m.lambda_per_s * T);
  };
  auto likelihood = [&](double T) {
    double p = 1;
    for (const Observation& o : obs) {
      const bool alive = o.time_s <= T;
      p *= alive ? (o.z ? 1 - m.p_miss : m.p_miss) : (o.z ? m.p_false : 1 - m.p_false);
    }
    return p;
  };
  auto simpson = [&](double a, double b, int n) {  // n even
    const double h = (b - a) / n;
    double s = density(a) * likelihood(a) + density(b) * likelihood(b);
    for (int i = 1; i < n; ++i) s += (i % 2 ? 4 : 2) * density(a + i * h) * likelihood(a + i * h);
    return s * h / 3;
  };
  // Breakpoints: the observation times and tq; integrate each piece (open at the jumps).
  std::vector<double> cuts{0.0};
  for (const Observation& o : obs) cuts.push_back(o.time_s);
  cuts.push_back(tq);
  std::sort(cuts.begin(), cuts.end());
  const double tail = tq + 60.0 / std::min(m.lambda_per_s, m.permanent_lambda_per_s);
  double total = 0, alive = 0;
  for (size_t i = 0; i + 1 < cuts.size(); ++i) {
    if (cuts[i + 1] <= cuts[i]) continue;
    const double eps = (cuts[i + 1] - cuts[i]) * 1e-12;
    total += simpson(cuts[i] + eps, cuts[i + 1] - eps, 2000);
  }
  // Beyond tq: split geometrically so both rates are resolved.
  for (double a = tq, w = 1.0 / std::max(m.lambda_per_s, m.permanent_lambda_per_s); a < tail; a += w, w *= 2) {
    const double piece = simpson(a + 1e-9, std::min(tail, a + w), 2000);
    total += piece;
    alive += piece;
  }
  return alive / total;
}

TEST(Survival, ClosedFormMatchesQuadratureOverDeathTime) {
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(0, 1);
  for (int trial = 0; trial < 60; ++trial) {
    ClassPersistence m;
    m.lambda_per_s = 1.0 / ((0.2 + 5 * u(rng)) * kDay);
    m.permanent_prior = trial % 3 == 0 ? 0.0 : 0.3 * u(rng);
    m.permanent_lambda_per_s = 1.0 / ((30 + 100 * u(rng)) * kDay);
    m.p_miss = 0.05 + 0.3 * u(rng);
    m.p_false = 0.01 + 0.2 * u(rng);
    std::vector<Observation> obs;
    double t = 0;
    const int L = 1 + trial % 8;
    const double p_seen = u(rng);
    for (int i = 0; i < L; ++i) {
      obs.push_back({t, static_cast<uint8_t>(u(rng) < p_seen)});
      t += u(rng) * 3 * kDay;
    }
    const double tq = obs.back().time_s + u(rng) * 4 * kDay;
    const double closed = SurvivalPosterior(obs, 0.0, tq, m);
    const double brute = BruteForcePosterior(obs, tq, m);
    EXPECT_NEAR(closed, brute, 1e-4 + 1e-3 * brute) << "trial " << trial;
  }
}

TEST(Survival, PaperExponentialWithoutObservationsIsThePrior) {
  ClassPersistence m;
  m.lambda_per_s = 1.0 / kDay;
  m.permanent_prior = 0.0;
  EXPECT_NEAR(SurvivalPosterior({}, 0.0, 2 * kDay, m), std::exp(-2.0), 1e-12);  // eq. 10
  EXPECT_NEAR(SurvivalFunction(kDay, m), std::exp(-1.0), 1e-12);
}

TEST(Survival, EvidenceMovesThePosteriorTheRightWay) {
  const ClassPersistence car = DefaultClassPersistence(semantic::kCar);
  // Seen once (a few scans within a minute): likely gone by the next visit in a week.
  std::vector<Observation> once{{0, 1}, {10, 1}, {20, 1}};
  const double p_once = SurvivalPosterior(once, 0, 7 * kDay, car);
  // Seen unmoved every week for ten weeks: the permanent component dominates.
  std::vector<Observation> ten;
  for (int w = 0; w < 10; ++w) ten.push_back({w * 7 * kDay, 1});
  const double p_ten = SurvivalPosterior(ten, 0, 10 * 7 * kDay, car);
  EXPECT_LT(p_once, 0.2);
  EXPECT_GT(p_ten, 0.9);
  // Seen, then its space seen empty many times: gone.
  std::vector<Observation> gone{{0, 1}, {kDay, 0}, {kDay + 1, 0}, {kDay + 2, 0}, {kDay + 3, 0}};
  EXPECT_LT(SurvivalPosterior(gone, 0, kDay + 3, car), 0.01);
  // A building-class feature seen once stays.
  const ClassPersistence wall = DefaultClassPersistence(semantic::kBuilding);
  EXPECT_GT(SurvivalPosterior(once, 0, 7 * kDay, wall), 0.9);
}

TEST(Survival, LongSequencesAreNumericallyStable) {
  const ClassPersistence m = DefaultClassPersistence(semantic::kCar);
  std::vector<Observation> obs;
  for (int i = 0; i < 5000; ++i) obs.push_back({i * 0.1, static_cast<uint8_t>(i % 7 != 0)});
  const double p = SurvivalPosterior(obs, 0, 600, m);
  EXPECT_TRUE(std::isfinite(p));
  EXPECT_GT(p, 0.99);
}

TEST(Survival, CollapsedPosteriorFollowsEquation8) {
  ClassPersistence m;
  m.lambda_per_s = 1.0 / kDay;
  m.p_miss = 0.2;
  m.p_false = 0.1;
  std::vector<Observation> obs{{0, 1}, {1, 0}, {2, 1}};
  const double s = std::exp(-1.0);
  const double a = 0.8 * 0.2 * 0.8 * s, b = 0.1 * 0.9 * 0.1 * (1 - s);
  EXPECT_NEAR(CollapsedPosterior(obs, 0, kDay, m), a / (a + b), 1e-12);
}

}  // namespace
}  // namespace mapkeep::persistence
