#include "core/persistence/factor_graph.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <string>

namespace mapkeep::persistence {
namespace {

constexpr double kLogFloor = -690.7755278982137;  // log(1e-300)

double SafeLog(double p) { return p > 1e-300 ? std::log(p) : kLogFloor; }

void NormaliseLog(std::vector<double>& m) {
  if (m.empty()) return;
  const double mx = *std::max_element(m.begin(), m.end());
  for (double& x : m) x -= mx;
}

int ArgMax(const std::vector<double>& m) {
  return static_cast<int>(std::max_element(m.begin(), m.end()) - m.begin());  // first on ties
}

uint32_t Root(std::vector<uint32_t>& parent, uint32_t i) {
  while (parent[i] != i) i = parent[i] = parent[parent[i]];
  return i;
}

// Message state for one run: per factor f and position k, the variable->factor and
// factor->variable messages (log domain), each of size K_v.
struct Messages {
  std::vector<std::vector<std::vector<double>>> v2f, f2v;
};

class Engine {
 public:
  explicit Engine(const FactorGraph& g) : g_(g) {
    const int F = g.num_factors();
    m_.v2f.resize(F);
    m_.f2v.resize(F);
    for (int f = 0; f < F; ++f) {
      const auto& vars = g.factor_variables(f);
      for (int v : vars) {
        m_.v2f[f].emplace_back(g.cardinality(v), 0.0);
        m_.f2v[f].emplace_back(g.cardinality(v), 0.0);
      }
    }
  }

  int PositionOf(int f, int v) const {
    const auto& vars = g_.factor_variables(f);
    return static_cast<int>(std::find(vars.begin(), vars.end(), v) - vars.begin());
  }

  // m_{v->f} = sum of the other factors' messages into v.
  std::vector<double> VarToFactor(int v, int f) const {
    std::vector<double> out(g_.cardinality(v), 0.0);
    for (int h : g_.variable_factors(v)) {
      if (h == f) continue;
      const auto& in = m_.f2v[h][PositionOf(h, v)];
      for (size_t x = 0; x < out.size(); ++x) out[x] += in[x];
    }
    NormaliseLog(out);
    return out;
  }

  // m_{f->v_k}(x) = max over the other variables of log f + their incoming messages.
  std::vector<double> FactorToVar(int f, int k) const {
    const auto& vars = g_.factor_variables(f);
    const auto& table = g_.factor_log_table(f);
    std::vector<double> out(g_.cardinality(vars[k]), -std::numeric_limits<double>::infinity());
    std::vector<int> x(vars.size(), 0);
    for (size_t idx = 0; idx < table.size(); ++idx) {
      double s = table[idx];
      for (size_t j = 0; j < vars.size(); ++j)
        if (static_cast<int>(j) != k) s += m_.v2f[f][j][x[j]];
      out[x[k]] = std::max(out[x[k]], s);
      for (int j = static_cast<int>(vars.size()) - 1; j >= 0; --j) {  // last varies fastest
        if (++x[j] < g_.cardinality(vars[j])) break;
        x[j] = 0;
      }
    }
    NormaliseLog(out);
    return out;
  }

  std::vector<double> Belief(int v) const {
    std::vector<double> b(g_.cardinality(v), 0.0);
    for (int h : g_.variable_factors(v)) {
      const auto& in = m_.f2v[h][PositionOf(h, v)];
      for (size_t x = 0; x < b.size(); ++x) b[x] += in[x];
    }
    NormaliseLog(b);
    return b;
  }

  Messages m_;

 private:
  const FactorGraph& g_;
};

std::vector<double> ToProbabilities(std::vector<double> log_b) {
  NormaliseLog(log_b);
  double s = 0;
  for (double& x : log_b) s += (x = std::exp(x));
  for (double& x : log_b) x /= s;
  return log_b;
}

// Exact two-pass max-product on a forest, decoding by backtracking from each root.
MaxProductResult RunForest(const FactorGraph& g) {
  const int V = g.num_variables();
  Engine e(g);
  // Node ids: variables 0..V-1, factors V..V+F-1. BFS from every unvisited variable.
  struct Node { int id; int parent; };  // parent node id or -1
  std::vector<Node> order;
  std::vector<uint8_t> seen(V + g.num_factors(), 0);
  for (int r = 0; r < V; ++r) {
    if (seen[r]) continue;
    seen[r] = 1;
    size_t head = order.size();
    order.push_back({r, -1});
    while (head < order.size()) {
      const Node n = order[head++];
      if (n.id < V) {
        for (int f : g.variable_factors(n.id))
          if (!seen[V + f]) { seen[V + f] = 1; order.push_back({V + f, n.id}); }
      } else {
        for (int v : g.factor_variables(n.id - V))
          if (!seen[v]) { seen[v] = 1; order.push_back({v, n.id}); }
      }
    }
  }
  auto send = [&](int from, int to) {
    if (from < V) {  // variable -> factor
      const int f = to - V;
      e.m_.v2f[f][e.PositionOf(f, from)] = e.VarToFactor(from, f);
    } else {
      const int f = from - V, k = e.PositionOf(f, to);
      e.m_.f2v[f][k] = e.FactorToVar(f, k);
    }
  };
  for (auto it = order.rbegin(); it != order.rend(); ++it)
    if (it->parent >= 0) send(it->id, it->parent);  // leaves -> roots
  for (const Node& n : order)
    if (n.parent >= 0) send(n.parent, n.id);        // roots -> leaves (parent already final)

  MaxProductResult r;
  r.exact = r.converged = true;
  r.iterations = 2;
  r.assignment.assign(V, -1);
  r.beliefs.resize(V);
  for (int v = 0; v < V; ++v) r.beliefs[v] = ToProbabilities(e.Belief(v));
  for (const Node& n : order) {
    if (n.id < V) {
      if (n.parent < 0) r.assignment[n.id] = ArgMax(e.Belief(n.id));
      continue;
    }
    // Factor with its parent variable fixed: best joint state of its children (each carrying
    // its upward message, i.e. the best of its subtree).
    const int f = n.id - V;
    const auto& vars = g.factor_variables(f);
    const auto& table = g.factor_log_table(f);
    const int kp = e.PositionOf(f, n.parent);
    const int xp = r.assignment[n.parent];
    std::vector<int> x(vars.size(), 0), best_x;
    double best = -std::numeric_limits<double>::infinity();
    for (size_t idx = 0; idx < table.size(); ++idx) {
      if (x[kp] == xp) {
        double s = table[idx];
        for (size_t j = 0; j < vars.size(); ++j)
          if (static_cast<int>(j) != kp) s += e.m_.v2f[f][j][x[j]];
        if (s > best) { best = s; best_x = x; }
      }
      for (int j = static_cast<int>(vars.size()) - 1; j >= 0; --j) {
        if (++x[j] < g.cardinality(vars[j])) break;
        x[j] = 0;
      }
    }
    for (size_t j = 0; j < vars.size(); ++j)
      if (static_cast<int>(j) != kp) r.assignment[vars[j]] = best_x[j];
  }
  r.log_value = g.LogValue(r.assignment);
  return r;
}

MaxProductResult RunLoopy(const FactorGraph& g, const MaxProductParams& p) {
  const int V = g.num_variables(), F = g.num_factors();
  Engine e(g);
  MaxProductResult r;
  for (int it = 0; it < p.max_iterations; ++it) {
    r.iterations = it + 1;
    for (int f = 0; f < F; ++f) {
      const auto& vars = g.factor_variables(f);
      for (size_t k = 0; k < vars.size(); ++k) e.m_.v2f[f][k] = e.VarToFactor(vars[k], f);
    }
    double change = 0.0;
    for (int f = 0; f < F; ++f) {
      const auto& vars = g.factor_variables(f);
      std::vector<std::vector<double>> fresh(vars.size());
      for (size_t k = 0; k < vars.size(); ++k) fresh[k] = e.FactorToVar(f, static_cast<int>(k));
      for (size_t k = 0; k < vars.size(); ++k) {
        auto& old = e.m_.f2v[f][k];
        for (size_t x = 0; x < old.size(); ++x) {
          const double nv = (1.0 - p.damping) * fresh[k][x] + p.damping * old[x];
          change = std::max(change, std::abs(nv - old[x]));
          old[x] = nv;
        }
        NormaliseLog(old);
      }
    }
    if (change <= p.tolerance) {
      r.converged = true;
      break;
    }
  }
  r.assignment.resize(V);
  r.beliefs.resize(V);
  for (int v = 0; v < V; ++v) {
    const auto b = e.Belief(v);
    r.assignment[v] = ArgMax(b);
    r.beliefs[v] = ToProbabilities(b);
  }
  if (p.refine_with_icm) {
    auto local = [&](int v) {
      double s = 0;
      for (int f : g.variable_factors(v)) s += g.factor_log_table(f)[g.TableIndex(f, r.assignment)];
      return s;
    };
    for (int sweep = 0; sweep < 100; ++sweep) {
      bool improved = false;
      for (int v = 0; v < V; ++v) {
        const int cur = r.assignment[v];
        double best = local(v);
        int best_x = cur;
        for (int x = 0; x < g.cardinality(v); ++x) {
          if (x == cur) continue;
          r.assignment[v] = x;
          const double s = local(v);
          if (s > best + 1e-12) { best = s; best_x = x; }
        }
        r.assignment[v] = best_x;
        improved |= best_x != cur;
      }
      if (!improved) break;
    }
  }
  r.log_value = g.LogValue(r.assignment);
  return r;
}

}  // namespace

int FactorGraph::AddVariable(int num_states) {
  cardinality_.push_back(std::max(1, num_states));
  var_factors_.emplace_back();
  return static_cast<int>(cardinality_.size()) - 1;
}

Result<int> FactorGraph::AddFactor(std::vector<int> variables, std::vector<double> table) {
  if (variables.empty()) return Status::InvalidArgument("factor graph: a factor needs at least one variable");
  size_t size = 1;
  for (size_t i = 0; i < variables.size(); ++i) {
    const int v = variables[i];
    if (v < 0 || v >= num_variables())
      return Status::InvalidArgument("factor graph: unknown variable " + std::to_string(v));
    for (size_t j = 0; j < i; ++j)
      if (variables[j] == v)
        return Status::InvalidArgument("factor graph: variable " + std::to_string(v) + " repeated in a factor");
    size *= static_cast<size_t>(cardinality_[v]);
  }
  if (table.size() != size)
    return Status::InvalidArgument("factor graph: table has " + std::to_string(table.size()) +
                                   " entries, the variables need " + std::to_string(size));
  std::vector<double> log_table(size);
  for (size_t i = 0; i < size; ++i) {
    if (!std::isfinite(table[i]) || table[i] < 0)
      return Status::InvalidArgument("factor graph: table entry " + std::to_string(i) +
                                     " is negative or not finite");
    log_table[i] = SafeLog(table[i]);
  }
  const int id = num_factors();
  for (int v : variables) var_factors_[v].push_back(id);
  factor_vars_.push_back(std::move(variables));
  factor_log_.push_back(std::move(log_table));
  return id;
}

bool FactorGraph::IsForest() const {
  const int V = num_variables();
  std::vector<uint32_t> parent(V + num_factors());
  std::iota(parent.begin(), parent.end(), 0u);
  for (int f = 0; f < num_factors(); ++f)
    for (int v : factor_vars_[f]) {
      const uint32_t a = Root(parent, v), b = Root(parent, V + f);
      if (a == b) return false;
      parent[a] = b;
    }
  return true;
}

size_t FactorGraph::TableIndex(int f, const std::vector<int>& assignment) const {
  size_t idx = 0;
  for (int v : factor_vars_[f]) idx = idx * cardinality_[v] + assignment[v];
  return idx;
}

double FactorGraph::LogValue(const std::vector<int>& assignment) const {
  double s = 0;
  for (int f = 0; f < num_factors(); ++f) s += factor_log_[f][TableIndex(f, assignment)];
  return s;
}

Result<MaxProductResult> RunMaxProduct(const FactorGraph& graph, const MaxProductParams& params) {
  if (params.damping < 0.0 || params.damping >= 1.0)
    return Status::InvalidArgument("max-product: damping must be in [0, 1)");
  if (!params.force_loopy && graph.IsForest()) return RunForest(graph);
  return RunLoopy(graph, params);
}

Result<std::vector<int>> BruteForceMpe(const FactorGraph& graph, size_t max_states) {
  double total = 1;
  for (int v = 0; v < graph.num_variables(); ++v) total *= graph.cardinality(v);
  if (total > static_cast<double>(max_states))
    return Status::ResourceExhausted("brute-force MPE: " + std::to_string(total) + " joint states");
  std::vector<int> x(graph.num_variables(), 0), best = x;
  double best_v = -std::numeric_limits<double>::infinity();
  while (true) {
    const double v = graph.LogValue(x);
    if (v > best_v) { best_v = v; best = x; }
    int j = graph.num_variables() - 1;
    for (; j >= 0; --j) {
      if (++x[j] < graph.cardinality(j)) break;
      x[j] = 0;
    }
    if (j < 0) break;
  }
  return best;
}

}  // namespace mapkeep::persistence
