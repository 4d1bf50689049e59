"""Benchmark 10: a stiff chain, u = unit step -> 1/(τ₁s+1) -> ... -> 1/(τ₂₀₀s+1), τ = logspace(-6, 0, 200), 5 s.

BDF and Radau, rtol 1e-6, atol 1e-9, on the compiled chain of
``blocks.Sensor(τ)`` (compiled once, outside the timing). Every contender
integrates the same ``system.rhs`` with scipy's ``solve_ivp`` and differs
only in what it is told about the Jacobian:

* **baseline: differences + sparsity**: ``jac_sparsity=system.jacobian_sparsity()``,
  scipy differences the rhs over the pattern's column groups (the path of a
  diagram whose blocks do not all trace, and of every nonlinear diagram before
  the exact Jacobians);
* **fused plan's constant matrix**: ``jac=system.linear_jacobian()``, what a
  diagram that is linear throughout got before (from the blocks' linear forms);
* **exact, constant** (what ``simulate`` passes now for this chain): the graph's
  Jacobian, evaluated once (every block affine);
* **exact, called**: ``jac=lambda t, y: system.jacobian(t, y)``, what a
  nonlinear diagram gets: the chain rule evaluated at every Jacobian update.

A **tanh chain** (x_i' = (tanh(x_{i-1}) - x_i) / τ_i: 200 ``TanhLag`` blocks,
defined here) repeats the comparison where the Jacobian depends on the
state: differences + sparsity against the exact Jacobian called. The
**coupled tanh chain** feeds ``u - 0.5 mean(x)`` into the first lag (a
``Sum`` of all 200 outputs and a ``Gain``): the Jacobian's first row is
dense, so differencing needs one rhs call per state for each Jacobian.

Each row has nfev (every rhs call, those that difference the Jacobian
included: scipy's own nfev, in the notes, leaves them out), njev and nlu
(in the notes) and the largest error against the
reference at 11 times: for the linear chain the exact solution
``expm`` of the augmented (triangular) matrix, for the tanh chains Radau at
rtol 1e-12 with the exact Jacobian.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
from scipy.integrate import solve_ivp
from timing import Config, Contender, Outcome, Section, interleaved, log, row_from

import blockflow
from blocks import Gain, Sensor, Step, Sum

N = 200
T1 = 5.0
RTOL, ATOL = 1e-6, 1e-9
TIMES = np.linspace(0.0, T1, 11)
TAUS = np.logspace(-6, 0, N)


class TanhLag(blockflow.Block):
    """x' = (tanh(u) - x) / tau, y = x."""

    def __init__(self, tau: float = 1.0) -> None:
        super().__init__()
        self.add_input("u", 1)
        self.add_output("y", 1, depends_on=())
        self.add_state("x", 1)
        self.add_param("tau", tau, positive=True)

    def output(self, t, x, u, p):
        return {"y": x}

    def deriv(self, t, x, u, p):
        return (np.tanh(u["u"]) - x) / p["tau"]


def chain(nonlinear: bool = False, coupled: bool = False) -> blockflow.Diagram:
    d = blockflow.Diagram()
    d.add("u", Step())
    prev = "u.y"
    if coupled:                     # lag0 reads u - 0.5 mean(x): a dense first row of the Jacobian
        d.add("mean", Sum("+" * N))
        d.add("k", Gain(0.5 / N))
        d.add("e", Sum("+-"))
        d.connect("u.y", "e.u0")
        d.connect("mean.y", "k.u")
        d.connect("k.y", "e.u1")
        prev = "e.y"
    for i, tau in enumerate(TAUS):
        d.add(f"lag{i}", TanhLag(float(tau)) if nonlinear else Sensor(float(tau)))
        d.connect(prev, f"lag{i}.u")
        prev = f"lag{i}.y"
        if coupled:
            d.connect(prev, f"mean.u{i}")
    return d


def exact_solution() -> np.ndarray:
    """x(t) at TIMES from expm of the augmented matrix [[0, 0], [b, A]] (the step is state 0).

    Its transpose is upper triangular, for which scipy's expm computes the
    diagonal and first superdiagonal exactly."""
    M = np.zeros((N + 1, N + 1))
    M[np.arange(1, N + 1), np.arange(N)] = 1.0 / TAUS
    M[np.arange(1, N + 1), np.arange(1, N + 1)] = -1.0 / TAUS
    z0 = np.zeros(N + 1)
    z0[0] = 1.0
    return np.array([scipy.linalg.expm(M.T * t).T @ z0 for t in TIMES]).T[1:]


def _solve(system, method, **jac) -> Outcome:
    """One run; nfev counts every rhs call, those scipy makes to difference the Jacobian included
    (scipy's own ``nfev`` leaves them out: it is in the notes)."""
    calls = [0]

    def rhs(t, y):
        calls[0] += 1
        return system.rhs(t, y)

    sol = solve_ivp(rhs, (0.0, T1), system.x0, method=method, rtol=RTOL, atol=ATOL, t_eval=TIMES, **jac)
    if sol.status != 0:
        raise RuntimeError(sol.message)
    return Outcome(calls[0], sol.y, info=f"njev {sol.njev}, nlu {sol.nlu}, scipy's nfev {sol.nfev:,}")


def _contenders(system, method, nonlinear: bool, repeats: int) -> list[Contender]:
    sparsity = system.jacobian_sparsity()
    out = [Contender("differences + sparsity (baseline)",
                     lambda: _solve(system, method, jac_sparsity=sparsity), repeats, warmup=True)]
    if not nonlinear:
        linear = system.linear_jacobian()
        if linear is not None:
            out.append(Contender("fused plan's constant matrix", lambda: _solve(system, method, jac=linear), repeats,
                                 warmup=True))
        out.append(Contender("exact, constant (simulate's choice)",
                             lambda: _solve(system, method, jac=system.jacobian(0.0, system.x0)), repeats, warmup=True))
    out.append(Contender("exact, called" + (" (simulate's choice)" if nonlinear else ""),
                         lambda: _solve(system, method, jac=lambda t, y: system.jacobian(t, y)), repeats, warmup=True))
    return out


CASES = (("stiff chain", False, False), ("stiff chain tanh", True, False), ("coupled tanh chain", True, True))


def run(cfg: Config) -> Section:
    rows, summary = [], []
    for name, nonlinear, coupled in CASES:
        system = blockflow.compile(chain(nonlinear, coupled))
        log(f"  {name}: {system.n_states} states, Jacobian {system.jacobian_kind}")
        if nonlinear:
            reference = solve_ivp(system.rhs, (0.0, T1), system.x0, method="Radau", rtol=1e-12, atol=1e-14,
                                  t_eval=TIMES, jac=system.jacobian).y
        else:
            reference = exact_solution()
        for method in ("BDF", "Radau"):
            bench = f"{name} {method}"
            contenders = _contenders(system, method, nonlinear, cfg.repeats)
            measured = interleaved(contenders)
            base = measured[contenders[0].name]
            for k, c in enumerate(contenders):
                m = measured[c.name]
                notes = ""
                if m.ok:
                    notes = f"{m.outcome.info}; max error {np.max(np.abs(m.outcome.value - reference)):.2g}"
                rows.append(row_from(bench, m, base, notes, is_baseline=k == 0))
            exact = measured[contenders[-1 if nonlinear else -2].name]
            if exact.ok and base.ok:
                summary.append(f"{bench}: the exact Jacobian at {exact.median / base.median:.3g}x the "
                               f"differences + sparsity path (nfev {exact.outcome.nfev:,} vs "
                               f"{base.outcome.nfev:,}; {exact.outcome.info} vs {base.outcome.info}).")
    return Section("10. Stiff chain: the exact Jacobian", __doc__.split("\n\n", 1)[1].strip(), rows, summary)
