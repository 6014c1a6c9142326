"""Portfolio choice in a stochastic-volatility market, thesis section 4.5.2 (after Ormoneit & Glynn)."""

from __future__ import annotations

import math

import numpy as np

from rlbench.protocol.spaces import Box, Discrete
from rlbench_server.problem import GenerativeProblem, Transition

# ---- the market (thesis 4.5.2); time is measured in years ---------------------------------
DRIFT = 1.03
"""pi: the stock's mean-adjusted drift per year (the riskless asset earns 0)."""
MEAN_VARIANCE = 0.3
"""v_hat: the long-run mean of the variance v (per year)."""
REVERSION = 10.0
"""phi: the speed of mean reversion of v (per year)."""
VOL_OF_VARIANCE = 5.0
"""rho: the volatility of the variance, dv has diffusion rho * v (per sqrt(year))."""

# ---- discretisation (our choice; the thesis gives none) -----------------------------------
TRADING_DAYS_PER_YEAR = 252
DT = 1.0 / TRADING_DAYS_PER_YEAR
"""One decision step: one trading day, in years."""
SUBSTEPS = 10
"""Integration sub-steps of the SDE within one decision step."""
H = DT / SUBSTEPS
HORIZON = 42
"""Decision steps in an episode: a two-month window of trading days (252 / 6)."""

# ---- the investor -------------------------------------------------------------------------
LEVELS = 10
"""The position A takes the values 0, 1/LEVELS, ..., 1 (thesis: {0.0, 0.1, ..., 1.0})."""
SELL, HOLD, BUY = 0, 1, 2
REWARDS = ("log-wealth", "sharpe")
"""The `reward` keyword: daily log returns (v1's default) or the window's modified Sharpe ratio at its end."""
START_PRICE = 1.0
START_POSITION = 1.0

STATIONARY_SHAPE = 1.0 + 2.0 * REVERSION / VOL_OF_VARIANCE**2
"""alpha = 1 + 2 phi / rho^2 = 1.8: v's stationary law is inverse gamma(alpha, beta)."""
STATIONARY_SCALE = 2.0 * REVERSION * MEAN_VARIANCE / VOL_OF_VARIANCE**2
"""beta = 2 phi v_hat / rho^2 = 0.24, so the stationary mean is beta / (alpha - 1) = v_hat."""

_DECAY = math.exp(-REVERSION * H)
_INFLOW = MEAN_VARIANCE * (1.0 - _DECAY)
VARIANCE_FLOOR = _INFLOW
"""After any sub-step v >= v_hat (1 - exp(-phi h)) > 0: the scheme cannot leave (0, inf)."""
_LOG_FACTOR_DRIFT = -(REVERSION + 0.5 * VOL_OF_VARIANCE**2) * H
_LOG_FACTOR_NOISE = VOL_OF_VARIANCE * math.sqrt(H)


def advance_market(variance: float, normals: np.ndarray) -> tuple[float, float]:
    """Integrate the market over one decision step; return (log(S'/S), v').

    `normals` has shape (SUBSTEPS, 2): column 0 drives the price, column 1 the variance.
    Per sub-step of length h (see the spec sheet of `Portfolio`):
        log S += (pi - v/2) h + sqrt(v h) Z1
        v      = exp(-(phi + rho^2/2) h + rho sqrt(h) Z2) v + v_hat (1 - exp(-phi h))
    """
    log_return = 0.0
    for z_price, z_variance in normals.tolist():
        log_return += (DRIFT - 0.5 * variance) * H + math.sqrt(variance * H) * z_price
        variance = math.exp(_LOG_FACTOR_DRIFT + _LOG_FACTOR_NOISE * z_variance) * variance + _INFLOW
    return log_return, variance


def expected_log_return(variance: float, steps: int) -> float:
    """E[log(S_n / S_0) | v_0 = variance] after `steps` decision steps, exact for this scheme.

    E[v_k] = v_hat + (v_0 - v_hat) exp(-phi h k) holds exactly for the variance scheme, and the
    price noise is independent of v_k, so E[log S_N - log S_0] = N h pi - (h/2) sum_k E[v_k].
    """
    n = steps * SUBSTEPS
    decays = np.exp(-REVERSION * H * np.arange(n))
    return n * H * DRIFT - 0.5 * H * float(np.sum(MEAN_VARIANCE + (variance - MEAN_VARIANCE) * decays))


class Portfolio(GenerativeProblem):
    """Move a portfolio between a stock and cash in small steps; volatility is stochastic.

    ## Description
    An investor holds a fraction A of its wealth in a stock and the rest in a riskless money
    market, in a market whose volatility wanders (Ormoneit & Glynn 2001; thesis 4.5.2). The
    thesis's modification makes the problem sequential: the position can only change by a
    small step per day, so reducing risk when volatility rises must be planned ahead.

    ## Spaces
    | space              | type                                              | units / meaning |
    |--------------------|---------------------------------------------------|-----------------|
    | state, observation | Box(low=[0, 0, 0], high=[inf, inf, 1]) f64        | [S price (S0 = 1), v variance per year, A position in [0, 1]] |
    | action             | Discrete(3)                                       | 0 sell: A - 0.1, 1 hold, 2 buy: A + 0.1 (clipped to [0, 1]) |

    The problem is fully observed: the observation is the state. The thesis's agent sees the
    "full state-variables": its policy is plotted against the position A_t and the volatility
    v_t (thesis Fig. 4.4, 4.5), so v is observed, not hidden. The price level S carries no
    information (the market is scale invariant) but is part of the state.

    ## Dynamics
    The thesis writes, with independent Brownian motions B, B~ and time in years,
        dS = pi S dt + sqrt(v) S dB
        dv = phi (v_hat - v) S dt + v rho dB~,     pi = 1.03, v_hat = 0.3, phi = 10, rho = 5.
    The "S" in the drift of dv is read as a typesetting slip and dropped:
        dv = phi (v_hat - v) dt + rho v dB~
    (the continuous-time GARCH(1,1) limit of Nelson 1990). Reasons: the text calls v
    "mean-reverting with noise", which is this equation; with the S factor the speed of
    reversion would depend on the price's arbitrary unit (rescaling S would change the
    market); and only without it is v_hat the mean of v. Its stationary law is inverse gamma
    with shape alpha = 1 + 2 phi / rho^2 = 1.8 and scale beta = 2 phi v_hat / rho^2 = 0.24
    (mean v_hat = 0.3; heavy right tail, infinite variance since alpha < 2).

    Time step: one decision per trading day, dt = 1/252 year, integrated in 10 sub-steps of
    h = dt/10. Per sub-step, with independent standard normals Z1, Z2:
        log S' = log S + (pi - v/2) h + sqrt(v h) Z1                 (log-Euler, v at the left)
        v'     = exp(-(phi + rho^2/2) h + rho sqrt(h) Z2) v + v_hat (1 - exp(-phi h))
    The variance scheme splits the SDE: the first term solves dv = -phi v dt + rho v dB~
    exactly (a geometric Brownian motion), the second adds the mean-reverting inflow
    phi v_hat dt integrated exactly. Both terms are positive, so v' >= v_hat (1 - exp(-phi h))
    > 0 for every draw and step size (no truncation needed; a plain Euler step can go
    negative, a log-Euler step on v explodes through its v_hat / v term when v is small),
    and E[v' | v] = v_hat + (v - v_hat) exp(-phi h) is the SDE's exact conditional mean.
    The price stays positive by construction.

    The position first snaps to the nearest level, then moves by the action and is clipped:
        A' = clip(round(10 A) + (action - 1), 0, 10) / 10.
    A' is the position held from this day's close to the next.

    ## Reward
    The log growth of wealth over the day, with the riskless rate mean-adjusted to 0:
        r = log(1 + A' (S' - S) / S)
    computed as log1p(A' expm1(log(S'/S))). The sum over an episode is log(W_T / W_0), the
    log-utility of final wealth. r is unbounded below as A' -> 1 (reward_range (-inf, inf)).

    Keyword `reward` (default "log-wealth", the reward above). With `reward="sharpe"` the
    reward is the thesis's path-dependent criterion instead (Fig. 4.6): every step pays 0
    except the one that completes the 42-day window, which pays
    `modified_sharpe_ratio(r_1..r_42)` of the window's daily log returns r_t (defined as
    above), and that step is terminal. To make this Markov the state carries the path:
        state = [S, v, A, t, r_1, ..., r_42]  (t = days done, r_k = 0 for k > t)
    with state_space Box(low=[0, 0, 0, 0, -inf x 42], high=[inf, inf, 1, 42, inf x 42]);
    the observation is still [S, v, A] (the same observation space, so a policy of the
    default problem runs unchanged; the agent no longer sees the whole state). A state
    with t = 42, reachable only through the generative models, is terminal: it pays 0 and
    stays put. The default is exactly the reward and state of v1.

    ## Start, termination, truncation
    S0 = 1; v0 is drawn from the stationary inverse gamma law (v0 = beta / G, G ~ Gamma(alpha)),
    so an episode is a random two-month window of the market; A0 = 1, fully invested, so the
    thesis's baseline "buy and hold" is the policy "always hold". No state is terminal (with
    reward="sharpe", the step that completes the window is); episodes are truncated after
    `horizon` = 42 trading days (two months). Discount gamma = 1:
    the score is the expected log wealth ratio over the window.

    ## Randomness
    `start` draws one gamma variate; `sample` draws a (10, 2) array of standard normals
    (with either `reward`, so both see the same market from the same generator).

    ## Baseline and metric
    `buy_and_hold_returns` runs the policy that keeps A fixed; `modified_sharpe_ratio` is the
    thesis's modified Sharpe ratio (see its docstring for the exact definition).

    ## Source
    Thesis section 4.5.2 (equations, constants, action set, reward, small-change restriction,
    two-month window, buy-and-hold baseline, modified Sharpe ratio), after Ormoneit & Glynn
    (2001). Reconstructions, not in the thesis: the reading of the dv equation, time in
    years, the daily step and 42-day window, the sub-step scheme, the step of 0.1 per
    decision, the start (stationary v0, A0 = 1) and the Sharpe ratio's exact formula.

    ## Version history
    - v1: first version. The `reward` keyword was added later without a version bump: its
      default leaves v1 unchanged, and keyword arguments are part of a problem's identity.
    """

    id = "portfolio"
    version = 1
    state_space = Box(np.array([0.0, 0.0, 0.0]), np.array([np.inf, np.inf, 1.0]))
    observation_space = state_space
    action_space = Discrete(3)
    discount = 1.0
    horizon = HORIZON
    reward_range = (-math.inf, math.inf)

    def __init__(self, reward: str = "log-wealth"):
        if reward not in REWARDS:
            raise ValueError(f"reward must be one of {REWARDS}, not {reward!r}")
        self.reward = reward
        if reward == "sharpe":  # the state carries the day count and the window's returns
            self.state_space = Box(
                np.concatenate([np.zeros(4), np.full(HORIZON, -np.inf)]),
                np.concatenate([[np.inf, np.inf, 1.0, HORIZON], np.full(HORIZON, np.inf)]),
            )

    def start(self, rng):
        variance = STATIONARY_SCALE / rng.gamma(STATIONARY_SHAPE)
        observation = np.array([START_PRICE, variance, START_POSITION])
        if self.reward == "sharpe":
            return np.concatenate([observation, np.zeros(1 + HORIZON)]), observation
        return observation, observation.copy()

    def sample(self, state, action, rng):
        price, variance, position = (float(x) for x in state[:3])
        if self.reward == "sharpe" and round(float(state[3])) >= HORIZON:
            return Transition(np.array(state, dtype=float), np.array(state[:3], dtype=float), 0.0, True)
        level = min(max(round(position * LEVELS) + int(action) - 1, 0), LEVELS)
        position = level / LEVELS
        log_return, variance = advance_market(variance, rng.standard_normal((SUBSTEPS, 2)))
        reward = math.log1p(position * math.expm1(log_return))
        observation = np.array([price * math.exp(log_return), variance, position])
        if self.reward == "log-wealth":
            return Transition(observation, observation.copy(), reward, False)
        day = round(float(state[3])) + 1
        returns = np.array(state[4:], dtype=float)
        returns[day - 1] = reward
        next_state = np.concatenate([observation, [day], returns])
        if day < HORIZON:
            return Transition(next_state, observation, 0.0, False)
        return Transition(next_state, observation, float(modified_sharpe_ratio(returns)), True)


def buy_and_hold_returns(
    rng: np.random.Generator, fraction: float = 1.0, steps: int = HORIZON, variance: float | None = None
) -> np.ndarray:
    """The daily rewards of one window under the policy that keeps A = `fraction` fixed.

    The window starts as `Portfolio.start` does (S0 = 1, v0 stationary, unless `variance` is
    given) but with the position set to `fraction`, and then always holds. fraction = 1 is
    the thesis's "buy and hold" (fully invested); fraction = 0 keeps everything in cash.
    """
    problem = Portfolio()
    state, _ = problem.start(rng)
    state[2] = fraction
    if variance is not None:
        state[1] = variance
    rewards = np.empty(steps)
    for t in range(steps):
        state, _, rewards[t], _ = problem.sample(state, HOLD, rng)
    return rewards


def modified_sharpe_ratio(returns, loss_volatility: float | None = None):
    """The thesis's modified Sharpe ratio of one window of per-step log returns.

    Thesis 4.5.2: the Sharpe ratio "divides our measure of performance by the average
    volatility (std. dev.) over the time period"; the modified version "simply uses the mean
    volatility whenever the investment amounts to a net loss", so bad luck in a volatile
    window is not down-weighted. Our exact definition, for returns r_1..r_n of one window:

        R     = sum_t r_t                          (log wealth ratio over the window)
        sigma = std(r_1..r_n) * sqrt(n)            (the window's realised volatility)
        ratio = R / sigma             if R > 0 and sigma > 0
                R / loss_volatility   otherwise (a net loss, or no variability at all)

    loss_volatility defaults to sqrt(v_hat * n * dt): the window volatility of the stock at
    its long-run mean variance (the "mean volatility"). `returns` may also be 2-d
    (windows x steps); the ratio is then computed per window. All-cash windows score 0.
    """
    returns = np.asarray(returns, dtype=np.float64)
    if returns.ndim == 2:
        return np.array([modified_sharpe_ratio(row, loss_volatility) for row in returns])
    if returns.ndim != 1 or returns.size == 0:
        raise ValueError("returns must be a non-empty 1-d array (or 2-d: windows x steps)")
    n = returns.size
    if loss_volatility is None:
        loss_volatility = math.sqrt(MEAN_VARIANCE * n * DT)
    total = float(np.sum(returns))
    sigma = float(np.std(returns, ddof=1)) * math.sqrt(n) if n > 1 else 0.0
    if total > 0.0 and sigma > 0.0:
        return total / sigma
    return total / loss_volatility
