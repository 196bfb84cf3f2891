"""A whole platoon as one linear system: the chain of predecessor/follower pairs.

The paper analyses one pair (Eq. 14-19). A platoon of ``n`` agents is a chain: the leader
flies its commands, agent ``k`` follows agent ``k - 1`` with Algorithm 1 (Eq. 10 or 8 with
Eq. 11 and Eq. 13). This module builds the chain from the one model definition in
:mod:`analysis.models` and linearizes it about the platoon's steady motion.

Frame. Every agent is described in the frame that moves with the leader's *nominal* motion
(speed ``v``, turn rate ``omega``): origin at the leader's nominal position, x along its nominal
heading, rotating at ``omega``. Agent ``k`` has the state ``z_k = [qx_k, qy_k, phi_k]`` (m, m,
rad): position and heading in that frame. Its kinematics are Eq. 4 (the ``motion`` model)
transformed to the frame,

    q_k' = motion(q_k, phi_k; v_k + d_v,k, omega_k + d_omega,k)[:2] - [v, 0] + omega [qy_k, -qx_k]
    phi_k' = omega_k + d_omega,k - omega,

with the follower's commands ``(v_k, omega_k) = guidance(z_{k-1}, z_k, v_{k-1})`` (the
``guidance`` model: Algorithm 1 lines 10-21, rotation invariant, so it holds in the frame as it
is). ``d_v,k`` (m/s), ``d_omega,k`` (rad/s) are a disturbance per agent (the noises of Eq. 4 as
inputs); the follower's law sees its predecessor's commanded speed, not its disturbance, as in
the simulator.

Equilibrium. The steady platoon follows from the pair equilibria of
:meth:`analysis.relative.RelativeModel.equilibrium` (Eq. 16 generalized): with the predecessor
at ``z_{k-1}`` and speed ``v_{k-1}``, ``psi_LoS = phi_{k-1} - lambda_prev``,
``q_k = q_{k-1} - rho [cos psi_LoS, sin psi_LoS]``, ``phi_k = psi_LoS + lambda_k`` and
``v_k = v_{k-1} rho / r_d`` (Eq. 11). In a turn with ``K_A - K_T != 2`` the pair equilibrium has
``rho != r_d``, so the speeds (and turn radii) change down the chain: the pairs are linearized
one by one, each at its own predecessor speed.

Outputs. Cross-track deviation of each agent from the leader's nominal path (m, left
positive: ``qy`` for a straight path; ``R - sign(R) |q - (0, R)|`` with ``R = v / omega`` for a
turn) and the spacing error ``r_LoS - r_d`` of each follower (m).

Only the downstream velocity law (Eq. 11) is a chain that flows from the leader to the tail;
the upstream law (Eq. 9) is rejected.
"""
from __future__ import annotations

import functools
import math
from typing import TYPE_CHECKING

import numpy as np

from analysis.checks import check_parameter
from analysis.models import build_casadi
from analysis.relative import RelativeModel

if TYPE_CHECKING:  # annotations only; imported lazily where used
    import control

__all__ = ["PlatoonChain", "ChainEquilibrium", "INTERCONNECT_MAX_AGENTS"]

#: Longest chain joined with ``control.interconnect`` by :meth:`PlatoonChain.linearize`
#: (``method="auto"``); longer chains are joined as a cascade (the same matrices).
INTERCONNECT_MAX_AGENTS = 40
#: Speed saturation used in the linearization (m/s): Eq. 11's ``v_max`` is not active at a
#: steady motion, so it is put out of reach.
_V_MAX = 1e9


def _check_model(model):
    if not isinstance(model, RelativeModel):
        raise TypeError(f"model must be an analysis.RelativeModel, got {type(model).__name__}")


def _check_agents(n_agents):
    if isinstance(n_agents, bool) or not isinstance(n_agents, (int, np.integer)):
        raise TypeError(f"n_agents must be an integer >= 2, got {n_agents!r}")
    if n_agents < 2:
        raise ValueError(f"n_agents must be an integer >= 2 (a leader and a follower), got {n_agents}")
    return int(n_agents)


@functools.lru_cache(maxsize=None)
def _agent_functions(lateral):
    """CasADi functions of the leader and of a follower in the moving frame (see module doc)."""
    import casadi as ca

    motion = build_casadi("motion")
    guidance = build_casadi("guidance" if lateral == "sine" else "guidance_small_angle")
    V, W = ca.SX.sym("v_nom"), ca.SX.sym("omega_nom")

    def frame_rhs(z, v_k, om_k):
        xdot = motion(ca.vertcat(z[0], z[1], 0, z[2]), ca.vertcat(v_k, om_k))
        return ca.vertcat(xdot[0] - V + W * z[1], xdot[1] - W * z[0], xdot[3] - W)

    def cross_track(z):
        # R - sign(R) |q - (0, R)| with R = v / omega, rationalized: exactly qy at omega = 0.
        qx, qy = z[0], z[1]
        c = W / V
        return (2 * qy - c * (qx**2 + qy**2)) / (1 + ca.sqrt((1 - c * qy) ** 2 + (c * qx) ** 2))

    # leader: inputs [omega_cmd, v_cmd, d_omega, d_v]
    z, u = ca.SX.sym("z", 3), ca.SX.sym("u", 4)
    leader = ca.Function(
        "leader", [z, u, V, W],
        [frame_rhs(z, u[1] + u[3], u[0] + u[2]), ca.vertcat(z, u[1], cross_track(z))],
        ["z", "u", "v_nom", "omega_nom"], ["zdot", "y"])
    # follower: inputs [qx_prev, qy_prev, phi_prev, v_prev, d_omega, d_v]; p = [r_d, kt, ka]
    z, u, p = ca.SX.sym("z", 3), ca.SX.sym("u", 6), ca.SX.sym("p", 3)
    cmd, los = guidance(ca.vertcat(u[0], u[1], 0, u[2]), ca.vertcat(z[0], z[1], 0, z[2]), u[3],
                        ca.vertcat(p, _V_MAX))
    follower = ca.Function(
        "follower", [z, u, p, V, W],
        [frame_rhs(z, cmd[0] + u[5], cmd[1] + u[4]),
         ca.vertcat(z, cmd[0], cross_track(z), los[0] - p[0])],
        ["z", "u", "p", "v_nom", "omega_nom"], ["zdot", "y"])
    jac = {}
    for name, f, extra in (("leader", leader, 2), ("follower", follower, 3)):
        zs = ca.SX.sym("z", 3)
        us = ca.SX.sym("u", f.size1_in(1))
        args = [ca.SX.sym(f"a{i}", f.size1_in(2 + i)) for i in range(extra)]
        zd, y = f(zs, us, *args)
        jac[name] = ca.Function(
            name + "_jacobian", [zs, us, *args],
            [ca.jacobian(zd, zs), ca.jacobian(zd, us), ca.jacobian(y, zs), ca.jacobian(y, us)])
    return leader, follower, jac["leader"], jac["follower"]


class ChainEquilibrium:
    """Steady motion of the whole platoon in the moving frame.

    Attributes
    ----------
    z : numpy.ndarray, shape (n, 3)
        ``[qx, qy, phi]`` of every agent (m, m, rad), leader first (zeros).
    speed : numpy.ndarray, shape (n,)
        Steady speed of every agent (m/s).
    pairs : list of analysis.relative.Equilibrium
        The pair equilibria (Eq. 16), one per follower.
    """

    def __init__(self, z, speed, pairs):
        self.z, self.speed, self.pairs = z, speed, pairs


class PlatoonChain:
    """A platoon of ``n_agents`` as a chain of predecessor/follower pairs (see module doc).

    Parameters
    ----------
    model : RelativeModel
        Gains and lateral law of every follower (Eq. 10 or 8); velocity law downstream (Eq. 11).
    n_agents : int
        Number of agents, leader included (>= 2).

    Examples
    --------
    >>> from analysis import RelativeModel
    >>> sys = PlatoonChain(RelativeModel(), 3).linearize(v=30.0, r_d=50.0, omega=0.0)
    >>> sys.nstates, sys.ninputs, sys.noutputs
    (9, 8, 5)
    """

    def __init__(self, model: RelativeModel, n_agents: int):
        _check_model(model)
        if model.velocity != "downstream":
            raise ValueError("PlatoonChain needs the downstream velocity law (Eq. 11), whose speeds "
                             f"flow from the leader to the tail; got velocity={model.velocity!r}")
        self.model = model
        self.n_agents = _check_agents(n_agents)

    def __repr__(self):
        return f"PlatoonChain({self.model!r}, n_agents={self.n_agents})"

    # -- labels ------------------------------------------------------------------------------
    @property
    def input_labels(self) -> list:
        """``omega_cmd`` (rad/s), ``v_cmd`` (m/s) of the leader, then ``d_omega[i]``, ``d_v[i]``."""
        n = self.n_agents
        return ["omega_cmd", "v_cmd"] + [f"d_omega[{i}]" for i in range(n)] + [f"d_v[{i}]" for i in range(n)]

    @property
    def output_labels(self) -> list:
        """``cross_track[i]`` (m) of every agent, then ``spacing_error[i]`` (m) of every follower."""
        n = self.n_agents
        return [f"cross_track[{i}]" for i in range(n)] + [f"spacing_error[{i}]" for i in range(1, n)]

    @property
    def state_labels(self) -> list:
        """``qx[i]``, ``qy[i]``, ``phi[i]`` agent by agent (m, m, rad)."""
        return [f"{s}[{i}]" for i in range(self.n_agents) for s in ("qx", "qy", "phi")]

    # -- equilibrium -------------------------------------------------------------------------
    def equilibrium(self, *, v: float, r_d: float, omega: float = 0.0) -> ChainEquilibrium:
        """Steady platoon motion built from the pair equilibria (Eq. 16 generalized).

        Parameters
        ----------
        v : float
            Leader's speed (m/s), > 0.
        r_d : float
            Desired separation (m), > 0.
        omega : float
            Leader's turn rate (rad/s); 0 is straight flight.

        Returns
        -------
        ChainEquilibrium

        Raises
        ------
        ValueError
            Bad parameters, or a pair without a forward equilibrium.
        """
        v = check_parameter("v", v)
        r_d = check_parameter("r_d", r_d)
        omega = check_parameter("omega", omega)
        n = self.n_agents
        z = np.zeros((n, 3))
        speed = np.empty(n)
        speed[0] = v
        pairs = []
        cache = {}
        for k in range(1, n):
            key = round(speed[k - 1], 12)
            eq = cache.get(key)
            if eq is None:
                eq = cache[key] = self.model.equilibrium(v=speed[k - 1], r_d=r_d, omega=omega)
            l1, l2, rho = eq.state
            los = z[k - 1, 2] - l1
            z[k, :2] = z[k - 1, :2] - rho * np.array([math.cos(los), math.sin(los)])
            z[k, 2] = los + l2
            speed[k] = speed[k - 1] * rho / r_d
            pairs.append(eq)
        return ChainEquilibrium(z, speed, pairs)

    # -- systems -----------------------------------------------------------------------------
    def _subsystems(self, v, r_d, omega, linear):
        import control

        leader, follower, jl, jf = _agent_functions(self.model.lateral)
        eq = self.equilibrium(v=v, r_d=r_d, omega=omega)
        p = np.array([r_d, self.model.k_target, self.model.k_attacker])
        systems = []
        for k in range(self.n_agents):
            name = f"agent{k}"
            states = [f"qx[{k}]", f"qy[{k}]", f"phi[{k}]"]
            outs = [f"qx[{k}]", f"qy[{k}]", f"phi[{k}]", f"v[{k}]", f"cross_track[{k}]"]
            if k == 0:
                ins = ["omega_cmd", "v_cmd", "d_omega[0]", "d_v[0]"]
                u0 = np.array([omega, v, 0.0, 0.0])
                args = (v, omega)
                fun, jfun = leader, jl
            else:
                ins = [f"qx[{k - 1}]", f"qy[{k - 1}]", f"phi[{k - 1}]", f"v[{k - 1}]",
                       f"d_omega[{k}]", f"d_v[{k}]"]
                outs = outs + [f"spacing_error[{k}]"]
                u0 = np.concatenate([eq.z[k - 1], [eq.speed[k - 1], 0.0, 0.0]])
                args = (p, v, omega)
                fun, jfun = follower, jf
            z0 = eq.z[k]
            if linear:
                A, B, C, D = (np.asarray(m) for m in jfun(z0, u0, *args))
                systems.append(control.StateSpace(A, B, C, D, states=states, inputs=ins, outputs=outs,
                                                  name=name, remove_useless_states=False))
                continue

            def upd(t, x, u, params=None, fun=fun, args=args):
                return np.asarray(fun(x, u, *args)[0]).ravel()

            def out(t, x, u, params=None, fun=fun, args=args):
                return np.asarray(fun(x, u, *args)[1]).ravel()

            systems.append(control.NonlinearIOSystem(upd, out, states=states, inputs=ins, outputs=outs,
                                                     name=name))
        return systems, eq

    def linearize(self, v: float, r_d: float, omega: float = 0.0, *, method: str = "auto") -> "control.StateSpace":
        """Linear model of the whole chain about its steady motion (``control.StateSpace``).

        Each agent is linearized exactly (CasADi Jacobians of the ``motion`` and ``guidance``
        models at the pair equilibria) and the agents are joined with ``control.interconnect``
        (signals matched by name). ``interconnect`` re-linearizes its result numerically
        through the chain's algebraic feedthrough (agent ``k``'s speed command passes its
        predecessor's on), which costs ``O(n^3)`` (minutes at 200 agents); for long chains the
        same connections are made as a cascade in ``O(n^2)``, identical matrices (tested).
        Every signal is a deviation from the steady motion.

        Parameters
        ----------
        v : float
            Leader's speed (m/s), > 0.
        r_d : float
            Desired separation (m), > 0.
        omega : float
            Leader's turn rate (rad/s); 0 is straight flight.
        method : {"auto", "interconnect", "cascade"}
            How the agents are joined; ``"auto"``: ``interconnect`` up to
            :data:`INTERCONNECT_MAX_AGENTS` agents, ``cascade`` beyond.

        Returns
        -------
        control.StateSpace
            States :attr:`state_labels` (3 n), inputs :attr:`input_labels` (2 + 2 n: the
            leader's turn-rate (rad/s) and speed (m/s) commands, a turn-rate and a speed
            disturbance per agent), outputs :attr:`output_labels` (2 n - 1: cross-track
            deviation of every agent from the leader's nominal path and spacing error of every
            follower, m). Attribute ``equilibrium`` holds the :class:`ChainEquilibrium`.
        """
        import control

        if method not in ("auto", "interconnect", "cascade"):
            raise ValueError(f"method must be 'auto', 'interconnect' or 'cascade', got {method!r}")
        if method == "auto":
            method = "interconnect" if self.n_agents <= INTERCONNECT_MAX_AGENTS else "cascade"
        systems, eq = self._subsystems(v, r_d, omega, linear=True)
        if method == "interconnect":
            sys = control.interconnect(systems, inplist=self.input_labels, outlist=self.output_labels,
                                       inputs=self.input_labels, outputs=self.output_labels,
                                       name=f"chain{self.n_agents}_linearized", check_unused=False)
        else:
            sys = self._join_as_cascade(systems)
        # a plain StateSpace with the exact matrices (converting an interconnected system
        # itself would re-linearize it numerically)
        sys = control.StateSpace(sys.A, sys.B, sys.C, sys.D, states=self.state_labels, inputs=self.input_labels,
                                 outputs=self.output_labels, name=f"chain{self.n_agents}_linearized",
                                 remove_useless_states=False)
        sys.equilibrium = eq
        return sys

    def _join_as_cascade(self, systems):
        """The same connections, exploiting that agent ``k`` only feeds agent ``k + 1``.

        With agent ``k``'s inputs ``u_k = M_k x + N_k u`` (``x`` all states, ``u`` the external
        inputs) its rows are ``A_k x_k + B_k (M_k x + N_k u)`` and its outputs
        ``C_k x_k + D_k (M_k x + N_k u)``; ``M_{k+1}, N_{k+1}`` are read off those outputs.
        """
        import control

        n = self.n_agents
        nx, labels_in = 3 * n, self.input_labels
        col = {name: i for i, name in enumerate(labels_in)}
        A = np.zeros((nx, nx))
        B = np.zeros((nx, len(labels_in)))
        C = np.zeros((2 * n - 1, nx))
        D = np.zeros((2 * n - 1, len(labels_in)))
        prev_y = prev_d = None
        for k, sk in enumerate(systems):
            M = np.zeros((sk.ninputs, nx))
            N = np.zeros((sk.ninputs, len(labels_in)))
            for i, name in enumerate(sk.input_labels):
                if name in col:
                    N[i, col[name]] = 1.0
                else:  # one of the predecessor's first four outputs (qx, qy, phi, v)
                    j = list(systems[k - 1].output_labels).index(name)
                    M[i], N[i] = prev_y[j], prev_d[j]
            rows = slice(3 * k, 3 * k + 3)
            A[rows] = sk.B @ M
            A[rows, rows] += sk.A
            B[rows] = sk.B @ N
            prev_y = sk.D @ M
            prev_y[:, rows] += sk.C
            prev_d = sk.D @ N
            C[k], D[k] = prev_y[4], prev_d[4]  # cross_track[k]
            if k:
                C[n - 1 + k], D[n - 1 + k] = prev_y[5], prev_d[5]  # spacing_error[k]
        return control.StateSpace(A, B, C, D, remove_useless_states=False)

    def nonlinear_system(self, v: float, r_d: float, omega: float = 0.0) -> "control.InterconnectedSystem":
        """The same chain, nonlinear (``control.InterconnectedSystem``), in the moving frame.

        Inputs are absolute (``omega_cmd`` rad/s, ``v_cmd`` m/s, disturbances); states
        :attr:`state_labels`. Attribute ``equilibrium`` holds the :class:`ChainEquilibrium`:
        ``equilibrium.z.ravel()`` with inputs ``[omega, v, 0, ...]`` is a steady state.

        Parameters
        ----------
        v, r_d, omega : float
            As in :meth:`linearize` (m/s, m, rad/s).

        Returns
        -------
        control.InterconnectedSystem
        """
        import control

        systems, eq = self._subsystems(v, r_d, omega, linear=False)
        sys = control.interconnect(systems, inplist=self.input_labels, outlist=self.output_labels,
                                   inputs=self.input_labels, outputs=self.output_labels,
                                   name=f"chain{self.n_agents}", check_unused=False)
        sys.equilibrium = eq
        return sys
