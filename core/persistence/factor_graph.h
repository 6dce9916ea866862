#pragma once
// A small general discrete factor graph with max-product inference (ProbPer-LiLo eq. 13-17).
//
// Variables have K >= 1 states; a factor is a non-negative table over 1..n variables. The graph
// defines psi(x) = prod_f f(x_f) (eq. 13, unnormalised). RunMaxProduct finds the MPE
// argmax_x psi(x) (eq. 14):
// - on trees and forests (the bipartite variable/factor graph has no cycle) it runs the exact
//   two-pass schedule (leaves -> root, root -> leaves) and decodes by backtracking from the
//   root, so the assignment is a true MPE even with ties;
// - otherwise it runs damped loopy max-product (log domain, normalised messages) and decodes by
//   the argmax of each variable's belief, then (optionally) improves the decoding by iterated
//   conditional modes until no single-variable change increases psi.
// Everything is computed in the log domain; a zero table entry is log(1e-300).
// Thread safety: a const FactorGraph may be used from many threads.

#include <cstdint>
#include <vector>

#include "core/common/status.h"

namespace mapkeep::persistence {

class FactorGraph {
 public:
  /// Adds a variable with `num_states` >= 1 states; returns its id (0, 1, ...).
  int AddVariable(int num_states);
  /// Adds a factor over `variables` (distinct ids) with `table` of prod K_v non-negative,
  /// finite entries, row-major: the LAST variable varies fastest. Returns the factor id.
  Result<int> AddFactor(std::vector<int> variables, std::vector<double> table);

  int num_variables() const { return static_cast<int>(cardinality_.size()); }
  int num_factors() const { return static_cast<int>(factor_vars_.size()); }
  int cardinality(int v) const { return cardinality_[v]; }
  const std::vector<int>& factor_variables(int f) const { return factor_vars_[f]; }
  const std::vector<double>& factor_log_table(int f) const { return factor_log_[f]; }
  const std::vector<int>& variable_factors(int v) const { return var_factors_[v]; }

  /// True when the bipartite graph has no cycle (a tree or a forest).
  bool IsForest() const;
  /// log psi(x) for a full assignment (size num_variables, each in range).
  double LogValue(const std::vector<int>& assignment) const;
  /// Index into factor f's table for the given full assignment.
  size_t TableIndex(int f, const std::vector<int>& assignment) const;

 private:
  std::vector<int> cardinality_;
  std::vector<std::vector<int>> var_factors_;
  std::vector<std::vector<int>> factor_vars_;
  std::vector<std::vector<double>> factor_log_;
};

struct MaxProductParams {
  int max_iterations = 200;     // loopy only: sweeps over all messages
  double damping = 0.5;         // loopy only: new = (1-d) * computed + d * old, in log domain
  double tolerance = 1e-9;      // loopy only: stop when no message changes more than this
  bool refine_with_icm = true;  // loopy only: iterated conditional modes after decoding
  bool force_loopy = false;     // use the loopy schedule even on forests (for tests)
};

struct MaxProductResult {
  std::vector<int> assignment;                 // the MPE estimate, one state per variable
  std::vector<std::vector<double>> beliefs;    // per variable: max-marginals, normalised to sum 1
  double log_value = 0.0;                      // log psi(assignment)
  bool exact = false;                          // forest schedule used (assignment is an MPE)
  bool converged = false;                      // forest: always; loopy: messages settled
  int iterations = 0;
};

/// Errors: an empty graph is fine (empty result); a variable without factors gets state 0.
Result<MaxProductResult> RunMaxProduct(const FactorGraph& graph, const MaxProductParams& params = {});

/// Exhaustive MPE by enumeration (for tests and tiny graphs): errors when prod K_v > max_states.
Result<std::vector<int>> BruteForceMpe(const FactorGraph& graph, size_t max_states = 1u << 22);

}  // namespace mapkeep::persistence
