"""The hand-written baselines and the scenarios every benchmark shares.

The MRAC baseline is the loop written by hand, with plain numpy, not with
blockflow: ``examples/mrac_reference.py`` (its docstring has the equations and
the state coordinates), the same reference the tests use. Here it is bound to
S3/S4's inputs: r = 2, n = 0.5 sin(16.1 t), γ = 3.35.
"""

from __future__ import annotations

import functools
import sys
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.integrate import solve_ivp
from timing import REPO, Outcome

if str(REPO) not in sys.path:         # the repository root, for the examples package
    sys.path.insert(0, str(REPO))

from examples import mrac  # noqa: E402
from examples.mrac_reference import STATE_LABELS, rohrs_rhs  # noqa: E402

GAMMA = 3.35
RTOL, ATOL = 1e-6, 1e-9


#: S3 and S4 written by hand: rhs(t, x) with x = [xm, θr, θy, xs, xp...].
rhs_nominal = rohrs_rhs("nominal", GAMMA)
rhs_truth = rohrs_rhs("truth", GAMMA)

#: blockflow's labels for the hand-written state order (to map states for the rhs check).
HAND_LABELS = list(STATE_LABELS)
THETA = "feedback_loop.parameter_estimates"


@dataclass(frozen=True)
class Scenario:
    name: str
    truth: bool
    t1: float

    @property
    def rhs(self):
        return rhs_truth if self.truth else rhs_nominal

    @property
    def n_states(self) -> int:
        return 7 if self.truth else 5

    @property
    def plant_tf(self) -> tuple[list[float], list[float]]:
        """The plant's numerator and denominator, for the peers' transfer-function blocks."""
        return ([458.0], [1.0, 31.0, 259.0, 229.0]) if self.truth else ([2.0], [1.0, 1.0])

    @property
    def plant(self):
        return mrac.TRUTH_PLANT if self.truth else mrac.NOMINAL_PLANT

    def diagram(self):
        return mrac.rohrs_diagram(self.plant)


S3 = Scenario("S3", truth=False, t1=100.0)
S4 = Scenario("S4", truth=True, t1=70.0)      # stop before the burst at ~73 s
SCENARIOS = (S3, S4)


def hand_run(sc: Scenario, method: str = "RK45", rtol: float = RTOL, atol: float = ATOL) -> Outcome:
    """The baseline: the hand-written rhs under solve_ivp; value = θ(t1)."""
    sol = solve_ivp(sc.rhs, (0.0, sc.t1), np.zeros(sc.n_states), method=method, rtol=rtol, atol=atol)
    if sol.status != 0:
        raise RuntimeError(f"hand-written {sc.name} failed: {sol.message}")
    return Outcome(sol.nfev, sol.y[1:3, -1].copy())


@functools.cache
def tight_theta(sc: Scenario) -> np.ndarray:
    """θ(t1) integrated far tighter (DOP853, rtol 1e-12): how exact each answer is."""
    return hand_run(sc, "DOP853", rtol=1e-12, atol=1e-14).value


def blockflow_theta(res) -> np.ndarray:
    return np.asarray(res.state(THETA))[:, -1]


def theta_check(value, baseline, exact) -> tuple[str, bool]:
    """Notes on a contender's θ(t1): its difference to the baseline and its error
    against the tight run.

    Flagged when that error is more than 10x the baseline's own error (and
    above 1e-4 |θ|): a different answer, or a looser integration. S4 at
    t = 70 is close to the burst, so it amplifies local errors a lot: there
    the hand-written RK45 itself is ~1e-2 off the tight run, and two correct
    realisations of the same plant differ by about as much.
    """
    if value is None or baseline is None:
        return "θ not checked", True
    value, baseline, exact = (np.asarray(v, float) for v in (value, baseline, exact))
    diff = float(np.max(np.abs(value - baseline)))
    err = float(np.max(np.abs(value - exact)))
    err_base = float(np.max(np.abs(baseline - exact)))
    ok = bool(np.all(np.isfinite(value))) and err <= max(10 * err_base, 1e-4 * float(np.max(np.abs(exact))))
    text = f"θ(T) = ({value[0]:.4f}, {value[1]:.4f}); |Δθ| vs hand {diff:.2g}, error vs tight {err:.2g}"
    return (text if ok else f"⚠ **differs** (hand's error {err_base:.2g}): {text}"), ok


# -- the chain of first-order lags ---------------------------------------------


def chain_matrix(n: int, tau: float = 1.0):
    """x' = A x + b for u = 1 -> 1/(tau s + 1) -> ... (n lags): dense for n <= 100, CSR above."""
    main = np.full(n, -1.0 / tau)
    sub = np.full(n - 1, 1.0 / tau)
    if n <= 100:
        a = np.diag(main) + np.diag(sub, -1)
    else:
        a = sp.diags([main, sub], [0, -1], format="csr")
    b = np.zeros(n)
    b[0] = 1.0 / tau
    return a, b


def chain_hand_run(a, b, t1: float = 10.0) -> Outcome:
    """The chain's baseline, from a prebuilt ``chain_matrix``."""
    def rhs(t, x):
        return a @ x + b

    sol = solve_ivp(rhs, (0.0, t1), np.zeros(b.size), method="RK45", rtol=RTOL, atol=ATOL)
    return Outcome(sol.nfev, sol.y[:, -1].copy())
