"""Continuous PID controller with a filtered derivative, output limits and back-calculation anti-windup."""

from __future__ import annotations

from typing import Any

import numpy as np

from blockflow import Block, BlockflowError, ParameterError
from blockflow.model import real_array

from ._util import check_array, fmt
from .nonlinear import _band_event, _band_guards, _band_mode, _replace


def _scalar(name: str, value: Any) -> float:
    return float(check_array("PID", name, value, max_ndim=0))


def _limits(value: Any) -> tuple[float, float] | None:
    if value is None:
        return None
    expected = "None or a pair (lower, upper) with lower < upper"
    pair = real_array(value, owner="PID", name="limits", finite=True, expected=expected)
    if pair.shape != (2,):
        raise ParameterError(f"PID parameter 'limits': got {value!r}, expected {expected}",
                             name="limits", value=value, block="PID")
    return float(pair[0]), float(pair[1])          # lower < upper: PID.check_params


class PID(Block):
    """Continuous PID controller on the error ``u``, with a filtered derivative and optional output limits.

    ::

        v  = kp u + I + D,            D = kd s/(tf s + 1) u
        y  = v                                   (no limits)
        y  = min(max(v, lower), upper)           (limits = (lower, upper), by mode)
        I' = ki u + kb (y - v)                   (back-calculation anti-windup)

    The derivative is realised with the filter state ``d``:
    ``d' = (u - d)/tf``, ``D = kd (u - d)/tf``. With limits, the active
    branch of the saturation is a mode (as in :class:`~blocks.Saturation`):
    it changes only at the events ``v = upper`` and ``v = lower``, so the
    loop is integrated exactly across them. While the output saturates, the
    back-calculation term ``kb (y - v)`` bleeds the integral back toward the
    limit (Åström and Hägglund); unsaturated it is 0.

    Default ``kb`` (``kb=None``): ``1/Tt`` with Åström and Hägglund's tracking
    time ``Tt = sqrt(Ti Td)``, ``Ti = kp/ki``, ``Td = kd/kp``, which is
    ``kb = sqrt(|ki/kd|)``; with ``kd = 0``, ``Tt = Ti``, so ``kb = |ki/kp|``.
    It is computed from the current ``kp``, ``ki``, ``kd``, so it follows a
    sweep of the gains; an override that leaves it undefined (``kp = 0``
    without a derivative term, ``kd = 0`` with one) is refused, as the
    constructor refuses ``kp = 0``: give ``kb`` then. Overrides of ``lower``
    and ``upper`` keep ``lower < upper``.

    A gain given as 0 removes its term: ``ki = 0`` declares no integral state,
    no ``ki`` parameter and no anti-windup; ``kd = 0`` no filter state and no
    ``kd``, ``tf`` parameters. Give a nonzero value to sweep a gain.

    Ports
    -----
    u : input, width 1, the control error
    y : output, width 1; depends on ``u`` (through ``kp`` and the derivative)

    States
    ------
    i : the integral ``I``, continuous, initial 0 (only when ``ki != 0``)
    d : the derivative filter's state, continuous, initial 0 (only when ``kd != 0``)
    m : discrete, the saturation mode in {-1, 0, +1} (only with ``limits``);
        set from ``v`` at the start of the run

    Parameters
    ----------
    kp : proportional gain
    ki : integral gain; 0 (default): no integral term
    kd : derivative gain; 0 (default): no derivative term
    tf : time constant of the derivative filter, > 0 (declared with ``kd``)
    limits : None (default) or ``(lower, upper)``, ``lower < upper``: the output
        limits, declared as the parameters ``lower`` and ``upper``
    kb : back-calculation gain, >= 0 (needs ``limits`` and ``ki != 0``); None: the
        default above (no ``kb`` parameter is declared then)

    Notes
    -----
    Events (with ``limits``), direction 0: ``upper`` (guard ``v - upper``:
    mode 0 <-> +1) and ``lower`` (guard ``v - lower``: mode 0 <-> -1); on a
    surface a guard reads the side of the current mode, and the modes follow
    the conventions of :mod:`blocks.nonlinear`.
    Without limits the block is linear: its traced ``output`` and ``deriv``
    are affine in the states and the input.

    References
    ----------
    K. J. Åström and T. Hägglund, *Advanced PID Control*, ISA, 2006, sec. 3.5
    (integrator windup, back-calculation and the tracking time).
    """

    def __init__(self, kp: Any, ki: Any = 0.0, kd: Any = 0.0, tf: Any = 0.01, limits: Any = None,
                 kb: Any = None) -> None:
        super().__init__()
        kp, ki, kd, tf = (_scalar(n, v) for n, v in (("kp", kp), ("ki", ki), ("kd", kd), ("tf", tf)))
        if not tf > 0:
            raise ParameterError(f"PID parameter 'tf': got {tf:g}, expected a value > 0", name="tf", value=tf,
                                 block="PID")
        lim = _limits(limits)
        self._has_i, self._has_d, self._has_lim = ki != 0, kd != 0, lim is not None
        if kb is not None:
            kb = _scalar("kb", kb)
            if kb < 0:
                raise ParameterError(f"PID parameter 'kb': got {kb:g}, expected a value >= 0", name="kb",
                                     value=kb, block="PID")
            if not (self._has_lim and self._has_i):
                raise ParameterError("PID parameter 'kb': back-calculation needs output limits and an integral "
                                     f"term; got limits={limits!r}, ki={ki:g} (drop kb, or give both)",
                                     name="kb", value=kb, block="PID")
        self._given_kb = kb is not None

        self.add_input("u", 1)
        self.add_output("y", 1, depends_on=("u",))
        if self._has_i:
            self.add_state("i", 1, initial=0.0)
        if self._has_d:
            self.add_state("d", 1, initial=0.0)
        if self._has_lim:
            self.add_discrete_state("m", 1, initial=0.0)
        self._i = self.state_slice("i") if self._has_i else None
        self._d = self.state_slice("d") if self._has_d else None
        self._m = self.state_slice("m") if self._has_lim else None

        self.add_param("kp", kp)
        if self._has_i:
            self.add_param("ki", ki)
        if self._has_d:
            self.add_param("kd", kd)
            self.add_param("tf", tf, positive=True)
        if self._has_lim:
            self.add_param("lower", lim[0])
            self.add_param("upper", lim[1])
            if self._given_kb:
                self.add_param("kb", kb, nonnegative=True)
            self.add_event("upper", direction=0)
            self.add_event("lower", direction=0)
        self.check_params(self.param_values())

    def check_params(self, p):
        if not self._has_lim:
            return
        self.require_params(p, p["lower"] < p["upper"], ("lower", "upper"), "lower < upper (limits=(lower, upper))")
        if self._has_i and not self._given_kb:      # the default kb of the docstring must exist
            if self._has_d:
                self.require_params(p, p["kd"] != 0, ("kd",), "kd != 0: the default kb = sqrt(|ki/kd|) is "
                                    "undefined for kd = 0; give kb")
            else:
                self.require_params(p, p["kp"] != 0, ("kp",), "kp != 0: the default kb = |ki/kp| (tracking "
                                    "time Ti = kp/ki) is undefined for kp = 0; give kb")

    # -- pieces ----------------------------------------------------------------
    def _parts(self, x, u, p):
        """``(x, e, v)`` shaped alike: ``(n,)``/``(1,)`` or ``(n, B)``/``(1, B)``."""
        x = np.asanyarray(x)               # arrays already (traced ones stay traced)
        e = np.asanyarray(u["u"])
        batched = x.ndim > 1 or e.ndim > 1 or any(np.ndim(p[name]) > 0 for name in self.params)
        if batched:
            x = x[:, np.newaxis] if x.ndim == 1 else x
            e = e[:, np.newaxis] if e.ndim == 1 else e
        v = p["kp"] * e
        if self._has_i:
            v = v + x[self._i]
        if self._has_d:
            v = v + p["kd"] * (e - x[self._d]) / p["tf"]
        return x, e, v

    def _saturated(self, x, v, p):
        m = x[self._m]
        return np.where(m > 0, p["upper"], np.where(m < 0, p["lower"], v))

    def _kb(self, p):
        if self._given_kb:
            return p["kb"]
        if self._has_d:
            return np.sqrt(np.abs(p["ki"] / p["kd"]))
        return np.abs(p["ki"] / p["kp"])

    # -- the block's functions ------------------------------------------------
    def output(self, t, x, u, p):
        x, e, v = self._parts(x, u, p)
        y = self._saturated(x, v, p) if self._has_lim else v
        return {"y": np.broadcast_to(y, (1, *np.broadcast_shapes(y.shape[1:], x.shape[1:])))}

    def deriv(self, t, x, u, p):
        x, e, v = self._parts(x, u, p)
        batch = np.broadcast_shapes(x.shape[1:], e.shape[1:], v.shape[1:])
        parts = []
        if self._has_i:
            di = p["ki"] * e
            if self._has_lim:
                m = x[self._m]
                with np.errstate(invalid="ignore", divide="ignore"):
                    di = di + np.where(m != 0, self._kb(p) * (self._saturated(x, v, p) - v), 0.0)
            parts.append(np.broadcast_to(di, (1, *batch)))
        if self._has_d:
            parts.append(np.broadcast_to((e - x[self._d]) / p["tf"], (1, *batch)))
        if not parts:
            return np.zeros((0, *batch))
        return np.concatenate(parts)

    def guards(self, t, x, u, p):
        if not self._has_lim:
            return {}
        x, e, v = self._parts(x, u, p)
        g_hi, g_lo = _band_guards(x[self._m], v, p["lower"], p["upper"])
        return {"upper": g_hi[0], "lower": g_lo[0]}

    def on_event(self, t, x, u, p, name):
        if name not in ("upper", "lower") or not self._has_lim:
            raise BlockflowError(f"PID: no event {name!r}; events are {list(self.events)}")
        x, e, v = self._parts(x, u, p)
        g = (v - p[name])[0]
        return self._with_mode(x, _band_event(x[self._m][0], g, name == "upper"))

    def on_restart(self, t, x, u, p):
        if not self._has_lim:
            return x
        x, e, v = self._parts(x, u, p)
        return self._with_mode(x, _band_mode(x[self._m], v, p["lower"], p["upper"])[0])

    def _with_mode(self, x, mode):
        return _replace(x, self._m.start, mode)      # a copy: x is the block's input

    def describe(self) -> str:
        d = self.param_values()
        text = f"kp={fmt(d['kp'])}"
        if self._has_i:
            text += f", ki={fmt(d['ki'])}"
        if self._has_d:
            text += f", kd={fmt(d['kd'])}, tf={fmt(d['tf'])}"
        if self._has_lim:
            text += f", limits [{fmt(d['lower'])}, {fmt(d['upper'])}]"
            if self._given_kb:
                text += f", kb={fmt(d['kb'])}"
        return text
