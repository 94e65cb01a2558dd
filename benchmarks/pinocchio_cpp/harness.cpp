// Pinocchio C++ timing harness for fdo-pin benchmarks.
//
// Usage: harness URDF_PATH [N_ITER] [--lock JOINT_NAME]... [--repeats R]
//
// Loads a fixed-base URDF, optionally locks joints (at the neutral configuration) with
// pinocchio::buildReducedModel, draws a fixed set of random states and prints, for each
// algorithm, the median over R repeats (default 9) of the mean wall time per call in
// nanoseconds:
//
//   # model <name> nq <nq> nv <nv> n_states <S> n_iter <N> repeats <R>
//   crba <ns_per_call>
//   rnea <ns_per_call>
//   coriolis_matrix <ns_per_call>
//   gravity <ns_per_call>
//   nle <ns_per_call>
//   aba <ns_per_call>
//   # checksum <value>
//
// Each repeat makes N_ITER calls (default 50000) per algorithm, cycling through the state
// set; the algorithms take turns within a repeat. They are called with
// Eigen::Ref<const Eigen::VectorXd> arguments, i.e. the explicit template instantiations
// compiled into the wheel's libpinocchio_default (the same code the Python bindings run).
// Default conventions are used (Convention::LOCAL for crba and aba; crba fills only the
// upper triangle of M). Random states are drawn once with a fixed seed.
//
// Built by benchmarks/pinocchio_bench.py; see there for the compile line.

#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/joint-configuration.hpp>
#include <pinocchio/algorithm/model.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/multibody.hpp>
#include <pinocchio/parsers/urdf.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <exception>
#include <random>
#include <string>
#include <vector>

namespace {

using Vec = Eigen::VectorXd;
using CRef = Eigen::Ref<const Vec>;

constexpr int kStates = 1000;
constexpr unsigned kSeed = 20240531u;

struct States {
  std::vector<Vec> q, v, a, tau;
};

States make_states(const pinocchio::Model & model, int n) {
  // Finite, non-degenerate position limits; otherwise sample in [-pi, pi].
  Vec lo = model.lowerPositionLimit, hi = model.upperPositionLimit;
  for (Eigen::Index i = 0; i < model.nq; ++i) {
    if (!std::isfinite(lo[i]) || !std::isfinite(hi[i]) || !(hi[i] > lo[i])) {
      lo[i] = -M_PI;
      hi[i] = M_PI;
    }
  }
  std::srand(kSeed);  // randomConfiguration draws from std::rand
  std::mt19937 gen(kSeed);
  std::uniform_real_distribution<double> unif(-1.0, 1.0);
  auto random_vec = [&](Eigen::Index size) {
    Vec x(size);
    for (Eigen::Index i = 0; i < size; ++i) x[i] = unif(gen);
    return x;
  };
  States s;
  for (int k = 0; k < n; ++k) {
    s.q.push_back(pinocchio::randomConfiguration(model, lo, hi));
    s.v.push_back(random_vec(model.nv));
    s.a.push_back(random_vec(model.nv));
    s.tau.push_back(random_vec(model.nv));
  }
  return s;
}

// Mean ns per call of `f(k)` over `n_iter` calls, k cycling through the state indices.
template<class F>
double time_once(F && f, long n_iter, int n_states) {
  const auto t0 = std::chrono::steady_clock::now();
  for (long i = 0, k = 0; i < n_iter; ++i) {
    f(static_cast<int>(k));
    if (++k == n_states) k = 0;
  }
  const auto t1 = std::chrono::steady_clock::now();
  return std::chrono::duration<double, std::nano>(t1 - t0).count() / static_cast<double>(n_iter);
}

double median(std::vector<double> x) {
  std::sort(x.begin(), x.end());
  const std::size_t m = x.size() / 2;
  return x.size() % 2 ? x[m] : 0.5 * (x[m - 1] + x[m]);
}

int usage(const char * argv0) {
  std::fprintf(stderr, "usage: %s URDF_PATH [N_ITER] [--lock JOINT_NAME]... [--repeats R]\n",
               argv0);
  return 2;
}

}  // namespace

int main(int argc, char ** argv) {
  std::string urdf;
  long n_iter = 50000;
  int repeats = 9;
  std::vector<std::string> locked;
  bool have_n_iter = false;
  for (int i = 1; i < argc; ++i) {
    const std::string arg = argv[i];
    if (arg == "--lock" && i + 1 < argc) {
      locked.emplace_back(argv[++i]);
    } else if (arg == "--repeats" && i + 1 < argc) {
      repeats = std::atoi(argv[++i]);
    } else if (!arg.empty() && arg[0] == '-') {
      return usage(argv[0]);
    } else if (urdf.empty()) {
      urdf = arg;
    } else if (!have_n_iter) {
      n_iter = std::atol(arg.c_str());
      have_n_iter = true;
    } else {
      return usage(argv[0]);
    }
  }
  if (urdf.empty() || n_iter <= 0 || repeats <= 0) return usage(argv[0]);

  pinocchio::Model model;
  try {
    pinocchio::Model full;
    pinocchio::urdf::buildModel(urdf, full);  // fixed base
    if (locked.empty()) {
      model = full;
    } else {
      std::vector<pinocchio::JointIndex> ids;
      for (const auto & name : locked) {
        if (!full.existJointName(name)) {
          std::fprintf(stderr, "error: no joint named '%s' in %s\n", name.c_str(), urdf.c_str());
          return 1;
        }
        ids.push_back(full.getJointId(name));
      }
      const Vec q0 = pinocchio::neutral(full);
      pinocchio::buildReducedModel(full, ids, q0, model);
    }
  } catch (const std::exception & e) {
    std::fprintf(stderr, "error: loading %s: %s\n", urdf.c_str(), e.what());
    return 1;
  }

  pinocchio::Data data(model);
  const States s = make_states(model, kStates);
  double checksum = 0.0;

  std::printf("# model %s nq %d nv %d n_states %d n_iter %ld repeats %d\n", model.name.c_str(),
              model.nq, model.nv, kStates, n_iter, repeats);
  // Round-robin over the algorithms in each repeat so slow drifts (CPU clock, other load)
  // hit all of them alike; repeat -1 is an untimed warm-up.
  const char * names[] = {"crba", "rnea", "coriolis_matrix", "gravity", "nle", "aba"};
  std::vector<std::vector<double>> samples(6);
  for (int r = -1; r < repeats; ++r) {
    int a = 0;
    auto run = [&](auto && f) {
      const double t = time_once(f, n_iter, kStates);
      if (r >= 0) samples[a].push_back(t);
      ++a;
    };
    run([&](int k) {
      checksum += pinocchio::crba(model, data, CRef(s.q[k]))(0, model.nv - 1);
    });
    run([&](int k) {
      checksum += pinocchio::rnea(model, data, CRef(s.q[k]), CRef(s.v[k]), CRef(s.a[k]))[0];
    });
    run([&](int k) {
      checksum += pinocchio::computeCoriolisMatrix(model, data, CRef(s.q[k]), CRef(s.v[k]))(0, 0);
    });
    run([&](int k) {
      checksum += pinocchio::computeGeneralizedGravity(model, data, CRef(s.q[k]))[0];
    });
    run([&](int k) {
      checksum += pinocchio::nonLinearEffects(model, data, CRef(s.q[k]), CRef(s.v[k]))[0];
    });
    run([&](int k) {
      checksum += pinocchio::aba(model, data, CRef(s.q[k]), CRef(s.v[k]), CRef(s.tau[k]))[0];
    });
  }
  for (int a = 0; a < 6; ++a) std::printf("%s %.1f\n", names[a], median(samples[a]));
  std::printf("# checksum %.17g\n", checksum);
  return 0;
}
