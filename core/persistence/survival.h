#pragma once
// The persistence model of ProbPer-LiLo V.A (eq. 1-10), after Rosen et al.'s Bayesian survival
// analysis, with one extension (a permanent/transient mixture prior, see below).
//
// A feature appears at time 0 and survives for an unknown time T; it persists at time t iff
// t <= T (eq. 1). Observations Z_i in {0, 1} at times t_i >= 0 are independent given the state,
// with miss and false detection probabilities P_M = P(Z=0 | X=1), P_F = P(Z=1 | X=0) (eq. 3-4).
// The survival prior f_T is
//     f_T(t) = pi * l_p e^{-l_p t} + (1 - pi) * l e^{-l t}
// i.e. with probability pi the feature is "permanent" (rate l_p, years) and otherwise transient
// with the class's rate l ("deaths per second", eq. 2). pi = 0 is exactly the paper's eq. 2.
// The mixture is what lets history matter: the exponential alone is memoryless, so an object
// seen unmoved for weeks would be no more likely to stay than one seen once; under the mixture
// long survival is evidence for the permanent component.
//
// SurvivalPosterior returns P(X_tq = 1 | Z_1:L) for a query time tq >= t_L by summing over the
// unknown death time T exactly: T falls in one of the intervals [t_k, t_{k+1}) between
// observations (t_0 = 0, t_{L+1} = inf), on each the likelihood is the constant
//     L_k = prod_{i<=k} P(z_i | 1) * prod_{i>k} P(z_i | 0)
// and the prior mass is S(t_k) - S(t_{k+1}), S the survival function (eq. 9-10), so
//     P(X_tq = 1 | Z) = L_L S(tq) / sum_k L_k (S(t_k) - S(t_{k+1})).
// Computed in the log domain (stable for thousands of observations).
// CollapsedPosterior is the paper's simplified eq. 6-8: all observations share X_tq.

#include <cstdint>
#include <span>
#include <vector>

namespace mapkeep::persistence {

/// Per-class parameters of the persistence model.
struct ClassPersistence {
  double lambda_per_s = 1.0 / (365.0 * 86400.0);  // transient death rate (eq. 2), 1/s
  double permanent_prior = 0.0;                   // pi: prior share of permanent objects
  double permanent_lambda_per_s = 1.0 / (10.0 * 365.0 * 86400.0);  // l_p, 1/s
  double p_miss = 0.2;    // P_M = P(Z=0 | X=1)   (eq. 3)
  double p_false = 0.05;  // P_F = P(Z=1 | X=0)   (eq. 3)
};

struct Observation {
  double time_s = 0.0;  // on the caller's timeline (seconds); sorted ascending in a sequence
  uint8_t z = 0;        // 1 = the feature was observed, 0 = its space was seen empty
  /// Per-observation overrides of P_M / P_F (< 0: the model's). A whole past session collapsed
  /// into one observation is more reliable than one scan, and "a car in this slot" is a false
  /// detection of the previous car more often than one scan's label noise.
  double p_miss = -1.0;
  double p_false = -1.0;
};

/// P(X_tq = 1 | Z) under the survival model above. The feature's appearance (time 0) is taken
/// as `appear_time_s` on the observations' timeline (clamped to <= the first observation);
/// tq is clamped to >= the last observation. With no observations it is the prior S(tq).
double SurvivalPosterior(std::span<const Observation> observations, double appear_time_s,
                         double query_time_s, const ClassPersistence& model);

/// The paper's collapsed form (eq. 6-10): P(X=1|Z) prop. to prod P(z_i|1) * S(tq - appear),
/// P(X=0|Z) prop. to prod P(z_i|0) * (1 - S(tq - appear)), normalised.
double CollapsedPosterior(std::span<const Observation> observations, double appear_time_s,
                          double query_time_s, const ClassPersistence& model);

/// S(t) = P(T > t) of the mixture prior (eq. 10).
double SurvivalFunction(double t_s, const ClassPersistence& model);

/// Documented defaults per SemanticKITTI class (see survival.cpp for the table and reasons).
ClassPersistence DefaultClassPersistence(uint16_t semantic_class);

}  // namespace mapkeep::persistence
