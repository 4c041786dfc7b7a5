"""The linear bench in contact: one state-space model for design checks and identification.

With the gear teeth in contact (no backlash crossing) the bench is linear: three inertias, a mesh
spring-damper and a shaft spring-damper, viscous friction. :func:`contact_state_space` is that
model; :func:`model_response` samples it with a zero-order hold, as a drive applies a torque held
over each period; :func:`admittance` is its continuous motor admittance wm/Tm, which the design's
rational-function algebra (``design.motor_impedance``) must equal (a test checks both against each
other and this model against the nonlinear simulation).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from .model import PlantModel


def zero_order_hold(A: np.ndarray, B: np.ndarray,
                    period: float) -> tuple[np.ndarray, np.ndarray]:
    """``x' = A x + B u`` sampled with ``u`` held over ``period`` (s): ``(Ad, Bd)`` from the
    matrix exponential of the augmented system, as ``scipy.signal.cont2discrete(..., 'zoh')``
    computes them (``scipy.linalg`` alone: every node process imports this module, and
    ``scipy.signal`` costs about a second of start-up)."""
    from scipy.linalg import expm
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = expm(M * period)
    return E[:n, :n], E[:n, n:]


#: Above this condition number of the eigenvectors, :func:`resolvent_row` solves instead.
EIGENVECTOR_CONDITION_MAX = 1e8


def resolvent_row(A: np.ndarray, B: np.ndarray, row: int):
    """``response(s) -> X`` of shape (len(s), inputs): row ``row`` of (sI - A)^-1 B at each
    complex ``s`` (s = jw for a continuous system, z = e^{jwT} for a sampled one).

    From the partial fractions over A's eigenvalues p_j (eigenvectors V): the row is
    sum_j R_j / (s - p_j) with R = V[row] * V^-1 B, a few divisions per point instead of an n x n
    solve; where V is ill-conditioned (eigenvalues that nearly coincide, a chain of delays) it
    solves (sI - A) X = B at each point."""
    poles, V = np.linalg.eig(A)
    if np.linalg.cond(V) < EIGENVECTOR_CONDITION_MAX:
        residues = V[row, :, None] * np.linalg.solve(V, B.astype(complex))   # (pole, input)
        return lambda s: (1.0 / (np.asarray(s)[:, None] - poles[None, :])) @ residues
    n = A.shape[0]

    def solved(s):
        s = np.asarray(s)
        return np.linalg.solve(s[:, None, None] * np.eye(n)[None] - A[None],
                               np.broadcast_to(B, (len(s),) + B.shape))[:, row, :]
    return solved


def prepare_zero_order_hold() -> None:
    """Import what :func:`zero_order_hold` needs now (``scipy.linalg``, about 0.5 s), not at its
    first call: a wall-clock node whose first stability check came mid-run stalled its loop."""
    import scipy.linalg  # noqa: F401


@dataclass(frozen=True)
class MeasurementChain:
    """What lies between the model and the recorded signals of a bench
    (:mod:`~backlash_control.core.imperfections`): the current loop's bandwidth (rad/s, 0: none)
    between the recorded torque command and the motor's torque, and whether the motor and the load
    speed are count differences of an encoder over one period (True) or speeds (False)."""

    current_loop_bandwidth: float = 0.0
    motor_differenced: bool = False
    load_differenced: bool = False

    @classmethod
    def from_params(cls, p: Mapping[str, Any]) -> 'MeasurementChain':
        """From a run's ``plant`` parameters (an older bag without them: the ideal chain)."""
        return cls(float(p.get('current_loop_bandwidth', 0.0)),
                   bool(p.get('sensor.encoder_counts_motor', 0)),
                   bool(p.get('sensor.encoder_counts_load', 0)))


IDEAL_CHAIN = MeasurementChain()


def contact_state_space(m: PlantModel, rigid: bool = False) -> tuple[np.ndarray, np.ndarray,
                                                                     np.ndarray]:
    """(A, B, C) of the bench in contact, input Tm, outputs (wm, wl).

    Three inertias: x = [wm, wg, wl, thm - thg, thg - thl]; rigid: x = [w1, wl, th1 - thl].
    """
    Jl, Ks, cs, Bl, Bm = m.J_load, m.K_shaft, m.c_shaft, m.B_load, m.B_motor
    if rigid:
        J1 = m.J_1
        A = np.array([[-(cs + Bm) / J1, cs / J1, -Ks / J1],
                      [cs / Jl, -(cs + Bl) / Jl, Ks / Jl],
                      [1.0, -1.0, 0.0]])
        B = np.array([[1.0 / J1], [0.0], [0.0]])
        C = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        return A, B, C
    Jm, Jg, Kg, cg = m.J_motor, m.J_gear, m.K_gear, m.c_gear
    A = np.array([[-(cg + Bm) / Jm, cg / Jm, 0.0, -Kg / Jm, 0.0],
                  [cg / Jg, -(cg + cs) / Jg, cs / Jg, Kg / Jg, -Ks / Jg],
                  [0.0, cs / Jl, -(cs + Bl) / Jl, 0.0, Ks / Jl],
                  [1.0, -1.0, 0.0, 0.0, 0.0],
                  [0.0, 1.0, -1.0, 0.0, 0.0]])
    B = np.array([[1.0 / Jm], [0.0], [0.0], [0.0], [0.0]])
    C = np.array([[1.0, 0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0, 0.0]])
    return A, B, C


def model_response(model: PlantModel, frequency_hz, period: float, rigid: bool = False,
                   chain: MeasurementChain = IDEAL_CHAIN) -> tuple[np.ndarray, np.ndarray]:
    """(wm/Tm, wl/Tm) of the linear bench sampled with a zero-order hold of ``period`` s.

    Exact for a torque held over each period and speeds sampled at its start, as the drive and
    the recorded run do; with a ``chain``, exact for what such a bench records: the current loop
    as a first-order lag inside the hold, and an encoder's speed as (theta[k] - theta[k-1]) / Tc.
    """
    A, B, C = contact_state_space(model, rigid)
    n = A.shape[0]
    # the motor's and the load's angle (integrators of the speeds) for the differenced outputs
    A = np.block([[A, np.zeros((n, 2))], [C, np.zeros((2, 2))]])
    B = np.vstack([B, np.zeros((2, 1))])
    C = np.hstack([C, np.zeros((2, 2))])
    angles = np.hstack([np.zeros((2, n)), np.eye(2)])
    if chain.current_loop_bandwidth > 0.0:
        wc = chain.current_loop_bandwidth
        A = np.block([[A, B], [np.zeros((1, A.shape[1])), -wc * np.ones((1, 1))]])
        B = np.vstack([np.zeros_like(B), [[wc]]])
        C = np.hstack([C, np.zeros((2, 1))])
        angles = np.hstack([angles, np.zeros((2, 1))])
    n = A.shape[0]
    Ad, Bd = zero_order_hold(A, B, period)
    z = np.exp(2j * np.pi * np.asarray(frequency_hz, dtype=float) * period)
    X = np.linalg.solve(z[:, None, None] * np.eye(n)[None] - Ad[None],
                        np.broadcast_to(Bd, (len(z), n, 1)))[:, :, 0]
    H = np.einsum('oi,fi->fo', C, X)
    theta = np.einsum('oi,fi->fo', angles, X)
    difference = (1.0 - 1.0 / z) / period
    motor = theta[:, 0] * difference if chain.motor_differenced else H[:, 0]
    load = theta[:, 1] * difference if chain.load_differenced else H[:, 1]
    return motor, load


def admittance(model: PlantModel, omega, rigid: bool = False) -> np.ndarray:
    """Continuous wm/Tm (rad/s per N*m) of the bench in contact at s = j*omega (rad/s)."""
    A, B, C = contact_state_space(model, rigid)
    s = 1j * np.atleast_1d(np.asarray(omega, dtype=float))
    n = A.shape[0]
    X = np.linalg.solve(s[:, None, None] * np.eye(n)[None] - A[None],
                        np.broadcast_to(B, (len(s), n, 1)))
    return X[:, :, 0] @ C[0]


def mode_frequencies(model: PlantModel, rigid: bool = False) -> np.ndarray:
    """Natural frequencies (rad/s) of the linear bench in contact, ascending."""
    A, _, _ = contact_state_space(model, rigid)
    w = np.abs(np.linalg.eigvals(A).imag)
    return np.unique(np.round(w[w > 1e-6], 6))
