"""One closed-loop step: the plant's integration with the saturated PD law, compiled once.

The offline runner's sampled loop, its batch of continuous runs and the shaper's prediction
(``pkm_shaper.prediction``) all advance the same closed loop: the plant's integration step
(:func:`pkm_plant.integrators.integrate_stops`) driven by the saturated PD law
(``pkm_msgs_py.control_law``, the one the controller computes). This module holds the two
ways that law acts, for all of them:

* :func:`hold_period`: zero-order hold, the sampled control timing of the graph: the torque
  of the PD law at the state at t_k, about (r, r_dot) sampled there, held through the
  period's stops;
* :func:`servo_segment`: the position-servo actuator inside every integrator stage, about a
  reference linear in time over the segment (the continuous timing, the paper's Simulink
  setting);

and :func:`interval_stops`, the stops of one interval as ``Plant.advance`` builds them from
output sample times.

The functions read the model only through the names ``_step`` (the model's integration
step, with :func:`~pkm_plant.integrators.integrate_stops`' signature: state, stops, record
flags, step, method, parameter vector, control vector, settings, outputs) and ``_A1, _A2``,
``_N`` (the actuated coordinates in the state [q, qd] and the number of coordinates). The
five-bar's are the module's own (compiled once and cached on disk); another robot model
gets the same closed loop about its own step with :func:`for_model`.
"""

from __future__ import annotations

import itertools
import types

from pkm_msgs_py.control_law import saturated_pd
from pkm_msgs_py.jit import njit
from pkm_plant import integrators as itg

__all__ = ["hold_period", "servo_segment", "interval_stops", "ClosedLoop", "for_model"]

# The five-bar: its integration step, its actuated coordinates theta1 = q[0], theta2 = q[2]
# in x = [q, qd] (rates at _N + _A1, _N + _A2), four coordinates.
_step = itg.integrate_stops
_A1, _A2, _N = 0, 2, 4
_COPIES = itertools.count()


def _hold_period(x, t_k, stops, record, r1, r2, rd1, rd2, gains, dt, method, p, c, s, out_x, out_aux, events,
                 state, K, y):
    """One control period under zero-order hold, from t_k through ``stops``.

    The torque is the PD law at x (now) about (r1, r2) and (rd1, rd2), gains = [kp1, kp2,
    kd1, kd2, tau_max1, tau_max2], held: c (the control vector, CTL_* indices) is set to
    MODE_HOLD with those torques and limits. The other arguments are the model step's (for
    the five-bar :func:`~pkm_plant.integrators.integrate_stops`); returns its (status, t).
    """
    tau1, _ = saturated_pd(gains[0], gains[2], gains[4], r1, rd1, x[_A1], x[_N + _A1])
    tau2, _ = saturated_pd(gains[1], gains[3], gains[5], r2, rd2, x[_A2], x[_N + _A2])
    c[itg.CTL_MODE] = itg.MODE_HOLD
    c[itg.CTL_TMAX1], c[itg.CTL_TMAX2] = gains[4], gains[5]
    c[itg.CTL_TAU1], c[itg.CTL_TAU2] = tau1, tau2
    return _step(x, t_k, stops, record, dt, method, p, c, s, out_x, out_aux, events, state, K, y)


def _servo_segment(x, t, stops, record, t_ref, r1, r2, v1, v2, gains, dt, method, p, c, s, out_x, out_aux,
                   events, state, K, y):
    """One segment of the continuous timing, from t through ``stops``: the PD law evaluated at
    every stage about r(t') = r + v (t' - t_ref) (c set to MODE_PD with the gains and that
    reference; no feed-forward torque). Returns the model step's (status, t)."""
    c[itg.CTL_MODE] = itg.MODE_PD
    c[itg.CTL_KP1], c[itg.CTL_KP2], c[itg.CTL_KD1], c[itg.CTL_KD2] = gains[0], gains[1], gains[2], gains[3]
    c[itg.CTL_TMAX1], c[itg.CTL_TMAX2] = gains[4], gains[5]
    c[itg.CTL_R1], c[itg.CTL_R2], c[itg.CTL_V1], c[itg.CTL_V2], c[itg.CTL_TR] = r1, r2, v1, v2, t_ref
    c[itg.CTL_TAU1], c[itg.CTL_TAU2] = 0.0, 0.0
    return _step(x, t, stops, record, dt, method, p, c, s, out_x, out_aux, events, state, K, y)


@njit(nogil=True)
def interval_stops(t, t_end, t_out, i_out, stops, flags):
    """The stops of one interval as Plant.advance builds them from the output times t_out[i_out:]
    in [t + 1e-12, t_end + 1e-12): the samples strictly inside, then t_end (recorded if it is
    a sample). Returns (number of stops, the next i_out)."""
    tol = 1e-12 * max(1.0, abs(t_end))
    m = 0
    i0 = i_out
    while i_out < t_out.shape[0] and t_out[i_out] < t_end + 1e-12:
        tk = t_out[i_out]
        if tk > t + tol and tk < t_end - tol:
            stops[m] = tk
            flags[m] = True
            m += 1
        i_out += 1
    stops[m] = t_end
    flags[m] = i_out > i0 and abs(t_out[i_out - 1] - t_end) <= tol
    return m + 1, i_out


hold_period = njit(nogil=True)(_hold_period)
servo_segment = njit(nogil=True)(_servo_segment)


class ClosedLoop(types.SimpleNamespace):
    """The closed-loop step of one robot model: ``hold_period`` and ``servo_segment``."""


def for_model(step, actuated: tuple[int, int] = (0, 2), n_coords: int = 4) -> ClosedLoop:
    """:func:`hold_period` and :func:`servo_segment` about another model's integration step.

    step : a compiled function with :func:`~pkm_plant.integrators.integrate_stops`' signature
        and control vector (CTL_* of :mod:`pkm_plant.integrators`); actuated : the indices of
        the two actuated coordinates in q; n_coords : len(q) (x = [q, qd]).

    The copies are compiled on first use and not cached on disk (numba's cache keys a
    function by its source, which the copies share with the five-bar's).
    """
    a1, a2 = (int(a) for a in actuated)
    if not (0 <= a1 < n_coords and 0 <= a2 < n_coords and a1 != a2):
        raise ValueError(f"actuated = {actuated!r}: expected two distinct indices in 0..{n_coords - 1}")
    fns = {}
    for name, fn in (("hold_period", _hold_period), ("servo_segment", _servo_segment)):
        g = dict(fn.__globals__, _step=step, _A1=a1, _A2=a2, _N=int(n_coords))
        copy = types.FunctionType(fn.__code__, g, fn.__name__, fn.__defaults__, fn.__closure__)
        # a name of its own: the compiled copy must not share its symbol with the cached
        # five-bar kernel that a later process loads from disk beside it
        copy.__qualname__ = f"{fn.__qualname__}_for_{getattr(step, '__name__', 'step')}_{next(_COPIES)}"
        fns[name] = njit(nogil=True, cache=False)(copy)
    return ClosedLoop(**fns)

