"""Helicopter hover under model uncertainty (Bayesian robustness), thesis chapter 10 and section 10.5."""

from __future__ import annotations

import math

import numpy as np

from rlbench.protocol.spaces import Box
from rlbench_server.problem import GenerativeProblem, Transition, TransitionBatch, standard_normals

# ---- the public near-hover model of the XCell Tempest (Abbeel, Ganapathi & Ng 2006) -------
SIM_DT = 0.01
"""Length of one Euler sub-step, in seconds."""
SUBSTEPS = 10
"""Euler sub-steps per control step (one control step = 0.1 s)."""
GRAVITY = 9.81
DRAG_VELOCITY = (0.18, 0.43, 0.49)
"""Body-frame linear drag on (u, v, w), per second."""
DRAG_RATE = (12.78, 10.12, 8.16)
"""Angular-rate drag on (p, q, r), per second."""
CONTROL_GAIN = (-33.04, -33.32, 70.54, -42.15)
"""Gains of the 4 controls: roll, pitch, yaw angular accelerations; body-z acceleration."""
TAIL_ROTOR_SIDE_THRUST = -0.54
"""Constant body-y acceleration of the tail rotor, m/s^2."""
GUST_STD = np.array([0.1941, 0.2975, 0.6058, 0.1508, 0.2492, 0.0734])
GUST_MEMORY = 0.8

NOMINAL_MODEL = np.array(DRAG_VELOCITY + DRAG_RATE + CONTROL_GAIN + (TAIL_ROTOR_SIDE_THRUST,))
"""The 11 model coefficients in state order: drag_velocity(3), drag_rate(3), control_gain(4), tail."""
MODEL_SIZE = len(NOMINAL_MODEL)
HOVER_COLLECTIVE = GRAVITY / -CONTROL_GAIN[3]
"""The collective that cancels gravity when level at the nominal model (0.2327...)."""

# ---- the task (RL-Competition hover) ------------------------------------------------------
MAX_POSITION = 20.0
MAX_VELOCITY = 10.0
MAX_RATE = 4.0 * math.pi
MIN_QW = math.cos(math.radians(30.0) / 2.0)
"""|q_w| below this means the attitude is more than 30 degrees away from level-facing-north."""
MAX_ACTION = 1.0
HORIZON = 6000
DISCOUNT = 0.95
MAX_STEP_COST = 3 * MAX_POSITION**2 + 3 * MAX_VELOCITY**2 + 3 * MAX_RATE**2 + (1.0 - MIN_QW**2)
"""The largest cost a non-failed step can have (1973.8...)."""

# ---- model uncertainty --------------------------------------------------------------------
MODEL_LOG_STD = 0.1
"""Prior: each coefficient is nominal * exp(0.1 * Z), Z ~ N(0, 1) independent (relative std ~10%)."""


def _draw_normals(rng: np.random.Generator) -> np.ndarray:
    """The standard normals behind one model draw."""
    return rng.standard_normal(MODEL_SIZE)


SMALL_BATCH = 32
"""Below this many instances `sample_batch` steps them one by one (measured: the loop is faster there)."""

# ---- state layout ---------------------------------------------------------------------------
POSITION = slice(0, 3)
VELOCITY = slice(3, 6)
RATE = slice(6, 9)
QUATERNION = slice(9, 13)
GUST = slice(13, 19)
STEP = 19
MODEL = slice(20, 20 + MODEL_SIZE)
STATE_SIZE = 20 + MODEL_SIZE


def _rotate(w, x, y, z, vx, vy, vz):
    """Rotate the vector v by the unit quaternion (w, x, y, z): q v q*."""
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (vx + w * tx + (y * tz - z * ty), vy + w * ty + (z * tx - x * tz), vz + w * tz + (x * ty - y * tx))


def _normalized(q) -> tuple[float, float, float, float]:
    w, x, y, z = (float(c) for c in q)
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if norm < 1e-12:
        return 1.0, 0.0, 0.0, 0.0
    if w < 0.0:
        norm = -norm  # q and -q are the same attitude; keep w >= 0
    return w / norm, x / norm, y / norm, z / norm


def _failed(position_body, velocity_body, rate, qw) -> bool:
    return (
        any(abs(c) > MAX_POSITION for c in position_body)
        or any(abs(c) > MAX_VELOCITY for c in velocity_body)
        or any(abs(c) > MAX_RATE for c in rate)
        or abs(qw) < MIN_QW
    )


def _normalized_batch(w, x, y, z):
    """`_normalized` for arrays of quaternion components."""
    norm = np.sqrt(w * w + x * x + y * y + z * z)
    zero = norm < 1e-12
    norm = np.where(zero, 1.0, np.where(w < 0.0, -norm, norm))
    return (
        np.where(zero, 1.0, w / norm),
        np.where(zero, 0.0, x / norm),
        np.where(zero, 0.0, y / norm),
        np.where(zero, 0.0, z / norm),
    )


def _failed_batch(position_body, velocity_body, rate, qw) -> np.ndarray:
    """`_failed` for arrays."""
    return (
        (np.abs(np.stack(position_body)) > MAX_POSITION).any(axis=0)
        | (np.abs(np.stack(velocity_body)) > MAX_VELOCITY).any(axis=0)
        | (np.abs(np.stack(rate)) > MAX_RATE).any(axis=0)
        | (np.abs(qw) < MIN_QW)
    )


class HelicopterHover(GenerativeProblem):
    """Hold an XCell Tempest helicopter in hover, robustly to an uncertain model and gusts.

    ## Description
    The near-hover model of the Stanford XCell Tempest (Abbeel, Ganapathi & Ng 2006), as
    served in the RL-Competition hover task, with the Bayesian model uncertainty of thesis
    chapter 10: each trajectory flies one model drawn from a prior over its coefficients,
    fixed for the whole trajectory (correlated error, not per-step noise), and the score is
    the expected return over models and gusts (thesis 10.3.2, "Bayesian stationary
    performance"). Evaluation flies models drawn with the server's secret, which no agent sees.

    ## Spaces
    Frames: world is North-East-Down (z down) with the origin at the hover target; body is
    x forward, y right, z down. The quaternion q = (w, x, y, z) rotates body vectors into the
    world; identity = level, facing north. Kept with w >= 0.

    | space       | type                                  | content |
    |-------------|---------------------------------------|---------|
    | state       | Box(31,) f64                          | see the state table |
    | observation | Box(12,) f64, bounds = failure limits | [u, v, w, x_err, y_err, z_err, p, q, r, qx, qy, qz] |
    | action      | Box(low=-1, high=1, shape=(4,)) f64   | [a0 lateral cyclic (roll), a1 longitudinal cyclic (pitch), a2 tail rotor (yaw), a3 collective] |

    | state index | meaning | units | bounds |
    |-------------|---------|-------|--------|
    | 0-2   | position relative to the target, world NED | m | unbounded |
    | 3-5   | velocity (u, v, w), body frame | m/s | unbounded |
    | 6-8   | angular rates (p, q, r), body frame | rad/s | unbounded |
    | 9-12  | attitude quaternion (w, x, y, z), body to world | - | [-1, 1] |
    | 13-18 | gust state: 3 body accelerations (m/s^2), 3 angular accelerations (rad/s^2) | | unbounded |
    | 19    | steps taken in the episode | - | [0, 6000] |
    | 20-30 | the model: drag_velocity(3), drag_rate(3), control_gain(4), tail_thrust | | sign of the nominal |

    The observation is the RL-Competition's 12 numbers: body-frame velocity, the position
    error expressed in the body frame, the angular rates and the quaternion's vector part,
    clipped to the failure limits (as the competition's Java code does). Gusts, the model,
    q_w and the step count are hidden: with the model hidden, the problem is a POMDP whose
    hidden part is static (thesis 10.1).

    ## Dynamics (a reconstruction; see Source)
    Gusts change once per control step, before integration, with Z ~ N(0, I_6):
        g' = 0.8 g + 0.2 * noise_level * GUST_STD * Z,
        GUST_STD = [0.1941, 0.2975, 0.6058, 0.1508, 0.2492, 0.0734].
    The control is then held for 10 explicit Euler sub-steps of h = 0.01 s. With the model's
    coefficients (nominal values in brackets) and R(q) the body-to-world rotation, each
    sub-step computes every right-hand side from the values at its start:
        x     += h * v_world                                      (v_world = R(q) v_body)
        a_body = -D_v * v_body + [0, T, k3 a3] + g[0:3]           D_v = [0.18, 0.43, 0.49],
                                                                  T = -0.54, k3 = -42.15
        v_world += h * (R(q) a_body + [0, 0, 9.81])               (gravity points down, +z)
        q     <- q * exp(h omega / 2)                             (rotation about omega by h |omega|)
        omega += h * (-D_w * omega + [k0 a0, k1 a1, k2 a2] + g[3:6])
                                                                  D_w = [12.78, 10.12, 8.16],
                                                                  k = [-33.04, -33.32, 70.54]
    q is renormalised after the sub-steps. Hover trim at the nominal model: a3 = 9.81/42.15
    = 0.2327 cancels gravity when level; the tail rotor's side thrust T must be balanced by a
    roll, or the helicopter drifts left (-y) at up to |T| / 0.43 = 1.26 m/s. With all
    controls 0 it falls freely (w' = w + h (9.81 - 0.49 w) per sub-step).

    ## Model uncertainty (Bayesian robustness, PEGASUS access)
    Prior over the 11 coefficients: m_i = nominal_i * exp(0.1 * Z_i), Z_i ~ N(0, 1)
    independent (log-normal, relative std ~10%, signs never flip; `model_std` changes the
    0.1, and model_std = 0 gives the nominal model). `start` draws the model once and stores
    it in the state; `sample` copies it unchanged, so `sample` is Markov and one seed fixes
    both the model and the noise. Held-out models: evaluation episodes start from generators
    the server derives from its secret, so every evaluation episode flies a fresh model drawn
    from the prior that the agent has never seen and cannot reproduce: the evaluation models
    are held out by construction, and training on them is impossible.

    ## Reward
    Quadratic cost of the next state (RL-Competition): r = -(|x|^2 + |v|^2 + |omega|^2 +
    qx^2 + qy^2 + qz^2). Failure replaces it with the worst non-failed step cost for this step
    and every step left: r = -MAX_STEP_COST * (6000 - t), t = steps taken before this one,
    MAX_STEP_COST = 3*20^2 + 3*10^2 + 3*(4 pi)^2 + (1 - cos^2 15deg) = 1973.8.
    reward_range = (-MAX_STEP_COST * 6000, 0).

    ## Start, termination, truncation
    Start at the target: at rest, level, facing north, gusts 0, step 0, model from the prior
    (evaluation: a held-out model). The episode terminates on failure: a component of the
    body-frame position error beyond 20 m, of the body velocity beyond 10 m/s, of the rates
    beyond 4 pi rad/s, or |q_w| < cos(15 deg) (attitude more than 30 degrees from level-
    facing-north, yaw included). It is truncated after `horizon` = 6000 steps (10 minutes).
    Every termination is a crash: a failure in the result record (`terminal_is_failure`).
    Discount gamma = 0.95.

    ## Randomness
    `start` draws 11 standard normals (the model); `sample` 6 standard normals (the gusts),
    also when noise_level = 0.

    ## Source
    Constants: the definitions page's facts, from the public port of the RL-Competition
    helicopter (rlpy/rlpy, rlpy/Domains/HelicopterHover.py, after Pieter Abbeel's RL-Community
    Java code; Abbeel, Ganapathi & Ng 2006). The integration order above, the gust update,
    the body-frame observation, the failure test and the penalty follow those public codes;
    this implementation is a reconstruction written from their description, not a port.
    Reconstruction choices and deviations: velocity 10 m/s as on the definitions page and in
    rlpy (the Java code uses 5 m/s); action bounds [-1, 1] (the Java MAX_ACTION); no steady
    wind (both codes default to zero wind); all three quaternion components in the cost (as
    the Java code); the failure penalty counts the failing step too (the Java multiplies by
    6000 - steps taken after the step, which is 0 for a failure on the last step); the
    discount 0.95 (rlpy; the Java task spec says 1); the log-normal prior, its 10% scale and
    drawing evaluation models from the secret are ours (the thesis's CMU Yamaha R-50 model and posterior are not
    public). A client-supplied quaternion is normalised first (zero norm: identity).

    ## Version history
    - v1: first version. Its failures (every termination) were declared later without a version bump:
      it is metadata for the result record and changes no dynamics.
    """

    id = "helicopter-hover"
    version = 1
    terminal_is_failure = True
    state_space = Box(
        np.concatenate(
            [
                np.full(9, -np.inf),
                np.full(4, -1.0),
                np.full(6, -np.inf),
                [0.0],
                np.where(NOMINAL_MODEL > 0, 0.0, -np.inf),
            ]
        ),
        np.concatenate(
            [
                np.full(9, np.inf),
                np.full(4, 1.0),
                np.full(6, np.inf),
                [float(HORIZON)],
                np.where(NOMINAL_MODEL > 0, np.inf, 0.0),
            ]
        ),
    )
    _OBSERVATION_LIMIT = np.array([MAX_VELOCITY] * 3 + [MAX_POSITION] * 3 + [MAX_RATE] * 3 + [1.0] * 3)
    observation_space = Box(-_OBSERVATION_LIMIT, _OBSERVATION_LIMIT.copy())
    action_space = Box(np.full(4, -MAX_ACTION), np.full(4, MAX_ACTION))
    discount = DISCOUNT
    horizon = HORIZON
    reward_range = (-MAX_STEP_COST * HORIZON, 0.0)

    def __init__(self, noise_level: float = 1.0, model_std: float = MODEL_LOG_STD):
        if noise_level < 0 or model_std < 0:
            raise ValueError("noise_level and model_std must be >= 0")
        self.noise_level = float(noise_level)
        self.model_std = float(model_std)

    def model_from_normals(self, normals: np.ndarray) -> np.ndarray:
        """Coefficients nominal * exp(model_std * Z) for standard normals Z (rows or one)."""
        return NOMINAL_MODEL * np.exp(self.model_std * np.asarray(normals))

    def initial_state(self, model: np.ndarray) -> np.ndarray:
        """The start state flying `model`: at the target, at rest, level, no gusts, step 0."""
        state = np.zeros(STATE_SIZE)
        state[QUATERNION.start] = 1.0
        state[MODEL] = model
        return state

    def start(self, rng):
        state = self.initial_state(self.model_from_normals(_draw_normals(rng)))
        return state, self.observe(state)

    def observe(self, state) -> np.ndarray:
        """The 12 observed numbers of a state, clipped to the failure limits."""
        w, x, y, z = _normalized(state[QUATERNION])
        position_body = _rotate(w, -x, -y, -z, *(float(c) for c in state[POSITION]))
        observation = np.array([*state[VELOCITY], *position_body, *state[RATE], x, y, z], dtype=np.float64)
        return np.clip(observation, self.observation_space.low, self.observation_space.high)

    def sample(self, state, action, rng):
        state = np.asarray(state, dtype=np.float64)
        a0, a1, a2, a3 = (min(max(float(c), -MAX_ACTION), MAX_ACTION) for c in np.asarray(action).reshape(4))
        gust = GUST_MEMORY * state[GUST] + (1.0 - GUST_MEMORY) * self.noise_level * GUST_STD * rng.standard_normal(6)
        dvx, dvy, dvz, dwp, dwq, dwr, k0, k1, k2, k3, tail = state[MODEL].tolist()
        g0, g1, g2, g3, g4, g5 = gust.tolist()
        px, py, pz = state[POSITION].tolist()
        p, q, r = state[RATE].tolist()
        qw, qx, qy, qz = _normalized(state[QUATERNION])
        vx, vy, vz = _rotate(qw, qx, qy, qz, *state[VELOCITY].tolist())  # world frame
        h = SIM_DT
        for _ in range(SUBSTEPS):
            px += h * vx
            py += h * vy
            pz += h * vz
            u, v, w = _rotate(qw, -qx, -qy, -qz, vx, vy, vz)
            ax, ay, az = _rotate(qw, qx, qy, qz, -dvx * u + g0, -dvy * v + tail + g1, -dvz * w + k3 * a3 + g2)
            vx += h * ax
            vy += h * ay
            vz += h * (az + GRAVITY)
            speed = math.sqrt(p * p + q * q + r * r)
            if speed > 0.0:
                half = 0.5 * h * speed
                s = math.sin(half) / speed
                dw, dx, dy, dz = math.cos(half), s * p, s * q, s * r
                qw, qx, qy, qz = (
                    qw * dw - qx * dx - qy * dy - qz * dz,
                    qw * dx + qx * dw + qy * dz - qz * dy,
                    qw * dy - qx * dz + qy * dw + qz * dx,
                    qw * dz + qx * dy - qy * dx + qz * dw,
                )
            p, q, r = (
                p + h * (-dwp * p + k0 * a0 + g3),
                q + h * (-dwq * q + k1 * a1 + g4),
                r + h * (-dwr * r + k2 * a2 + g5),
            )
        qw, qx, qy, qz = _normalized((qw, qx, qy, qz))
        velocity_body = _rotate(qw, -qx, -qy, -qz, vx, vy, vz)
        position_body = _rotate(qw, -qx, -qy, -qz, px, py, pz)
        steps = min(int(state[STEP]), HORIZON)
        next_state = np.empty(STATE_SIZE)
        next_state[POSITION] = (px, py, pz)
        next_state[VELOCITY] = velocity_body
        next_state[RATE] = (p, q, r)
        next_state[QUATERNION] = (qw, qx, qy, qz)
        next_state[GUST] = gust
        next_state[STEP] = min(steps + 1, HORIZON)
        next_state[MODEL] = state[MODEL]
        failed = _failed(position_body, velocity_body, (p, q, r), qw)
        if failed:
            reward = -MAX_STEP_COST * max(HORIZON - steps, 1)
        else:
            reward = -(
                px * px
                + py * py
                + pz * pz
                + sum(c * c for c in velocity_body)
                + p * p
                + q * q
                + r * r
                + qx * qx
                + qy * qy
                + qz * qz
            )
        return Transition(next_state, self.observe(next_state), float(reward), failed)

    # ---- many instances at once: the same arithmetic on arrays, bit for bit (tests/test_batched.py) ----

    def observations(self, states: np.ndarray) -> np.ndarray:
        """`observe` for a batch of states."""
        w, x, y, z = _normalized_batch(*states[:, QUATERNION].T)
        position_body = _rotate(w, -x, -y, -z, *states[:, POSITION].T)
        observations = np.column_stack([states[:, VELOCITY], *position_body, states[:, RATE], x, y, z])
        return np.clip(observations, self.observation_space.low, self.observation_space.high)

    def start_batch(self, generators):
        states = np.zeros((len(generators), STATE_SIZE))
        states[:, QUATERNION.start] = 1.0
        states[:, MODEL] = self.model_from_normals(standard_normals(generators, MODEL_SIZE))
        return states, self.observations(states)

    def sample_batch(self, states, actions, generators):
        if len(states) < SMALL_BATCH:  # numpy's per-call overhead outweighs the loop's
            return super().sample_batch(states, actions, generators)
        a0, a1, a2, a3 = np.minimum(np.maximum(np.asarray(actions, dtype=np.float64), -MAX_ACTION), MAX_ACTION).T
        gust = GUST_MEMORY * states[:, GUST] + (1.0 - GUST_MEMORY) * self.noise_level * GUST_STD * standard_normals(
            generators, 6
        )
        dvx, dvy, dvz, dwp, dwq, dwr, k0, k1, k2, k3, tail = states[:, MODEL].T
        g0, g1, g2, g3, g4, g5 = gust.T
        px, py, pz = states[:, POSITION].T
        p, q, r = states[:, RATE].T
        qw, qx, qy, qz = _normalized_batch(*states[:, QUATERNION].T)
        vx, vy, vz = _rotate(qw, qx, qy, qz, *states[:, VELOCITY].T)  # world frame
        h = SIM_DT
        for _ in range(SUBSTEPS):
            px, py, pz = px + h * vx, py + h * vy, pz + h * vz
            u, v, w = _rotate(qw, -qx, -qy, -qz, vx, vy, vz)
            ax, ay, az = _rotate(qw, qx, qy, qz, -dvx * u + g0, -dvy * v + tail + g1, -dvz * w + k3 * a3 + g2)
            vx, vy, vz = vx + h * ax, vy + h * ay, vz + h * (az + GRAVITY)
            speed = np.sqrt(p * p + q * q + r * r)
            turning = speed > 0.0
            half = 0.5 * h * speed
            sine = np.sin(half) / np.where(turning, speed, 1.0)
            dw, dx, dy, dz = np.cos(half), sine * p, sine * q, sine * r
            qw, qx, qy, qz = (
                np.where(turning, qw * dw - qx * dx - qy * dy - qz * dz, qw),
                np.where(turning, qw * dx + qx * dw + qy * dz - qz * dy, qx),
                np.where(turning, qw * dy - qx * dz + qy * dw + qz * dx, qy),
                np.where(turning, qw * dz + qx * dy - qy * dx + qz * dw, qz),
            )
            p, q, r = (
                p + h * (-dwp * p + k0 * a0 + g3),
                q + h * (-dwq * q + k1 * a1 + g4),
                r + h * (-dwr * r + k2 * a2 + g5),
            )
        qw, qx, qy, qz = _normalized_batch(qw, qx, qy, qz)
        velocity_body = _rotate(qw, -qx, -qy, -qz, vx, vy, vz)
        position_body = _rotate(qw, -qx, -qy, -qz, px, py, pz)
        steps = np.minimum(np.trunc(states[:, STEP]), HORIZON)
        next_states = np.column_stack(
            [
                px,
                py,
                pz,
                *velocity_body,
                p,
                q,
                r,
                qw,
                qx,
                qy,
                qz,
                gust,
                np.minimum(steps + 1, HORIZON),
                states[:, MODEL],
            ]
        )
        failed = _failed_batch(position_body, velocity_body, (p, q, r), qw)
        u, v, w = velocity_body
        cost = (
            px * px + py * py + pz * pz + (u * u + v * v + w * w) + p * p + q * q + r * r + qx * qx + qy * qy + qz * qz
        )
        rewards = np.where(failed, -MAX_STEP_COST * np.maximum(HORIZON - steps, 1), -cost)
        return TransitionBatch(next_states, self.observations(next_states), rewards, failed)
