"""The recognizer's per-step arithmetic as compiled kernels (numba).

A recognizer step (paper section 4.1: every predictor's a-priori error, eq. 4; the averaged
errors; the three hypothesis tests; one recursive-least-squares update; the posterior, eq. 5)
is a few hundred floating-point operations on arrays of a few dozen entries. Written as numpy
calls it cost about ten calls and their Python around them per control step, most of a
decision's time; here it is one compiled call. `SituationRecognizer` (`recognizer`) keeps
the state and the interface, and documents the algorithm; these functions are its
arithmetic, in the same order of cases.

Floating point: numba compiles without ``fastmath``, so every operation is IEEE and done in
the order written (no reassociation, no fused multiply-add contraction), and a run is
reproducible bit for bit with itself. The sums are sequential loops, where the numpy version
summed through BLAS, so results differ from it by rounding only
(tests/test_learners_reference.py holds them to textbook references).

Nothing here raises: a step that would overflow or make a predictor non-finite returns a code
and writes nothing, and the recognizer raises the error that names the bad input.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["CASES", "OK", "OVERFLOW", "REJECTED", "recognizer_infer", "recognizer_step"]

# cache=True: compiled once per machine into __pycache__ (or numba's user cache where that
# is read-only), so a worker process loads the machine code instead of compiling again.
_jit = numba.njit(cache=True, nogil=True)

OK, OVERFLOW, REJECTED = 0, 1, 2
CASES = ("assimilate", "allocate", "ignore", "candidate", "capped")
_ASSIMILATE, _ALLOCATE, _IGNORE, _CANDIDATE, _CAPPED = 0, 1, 2, 3, 4


@_jit
def _gains(block: np.ndarray, phi: np.ndarray, y: np.ndarray, g: np.ndarray) -> float:
    """g = B phi - [0; y] = [u; W^T phi - y] for one block B = [P; W^T]; returns the squared
    a-priori error ||y - W^T phi||^2 (eq. 4)."""
    d = phi.shape[0]
    err = 0.0
    for i in range(block.shape[0]):
        acc = 0.0
        for j in range(d):
            acc += block[i, j] * phi[j]
        if i >= d:
            acc -= y[i - d]
            err += acc * acc
        g[i] = acc
    return err


@_jit
def _downdate(block: np.ndarray, phi: np.ndarray, g: np.ndarray, out: np.ndarray) -> bool:
    """The RLS update of a block into `out` (`predictors._downdated`'s arithmetic): with
    h = g / sqrt(max(1 + phi^T u, 1)), out = B - h h[:d]^T. False, with `out` garbage, where
    the result would not be finite."""
    d = phi.shape[0]
    s = 0.0
    for j in range(d):
        s += g[j] * phi[j]
    # 1 + phi^T P phi >= 1 in exact arithmetic (P positive definite); rounding must not
    # shrink it. A NaN stays NaN (as Python's max(nan, 1.0)) and fails below.
    denom = 1.0 + s
    if denom < 1.0:
        denom = 1.0
    if not math.isfinite(denom):
        return False
    scale = 1.0 / math.sqrt(denom)
    ok = True
    for i in range(block.shape[0]):
        hi = g[i] * scale
        for j in range(d):
            # h_i h_j and h_j h_i are the same product: P stays exactly symmetric.
            v = block[i, j] - hi * (g[j] * scale)
            out[i, j] = v
            if not math.isfinite(v):
                ok = False
    return ok


@_jit
def _posterior_into(avg: np.ndarray, n: int, sigma: float, out: np.ndarray) -> None:
    """Eq. 5 over avg[:n] into out[:n] (`recognizer._posterior_values`'s arithmetic)."""
    best = avg[0]
    for j in range(1, n):
        if avg[j] < best:
            best = avg[j]
    total = 0.0
    for j in range(n):
        w = math.exp(-((avg[j] - best) / sigma / sigma / 2.0))
        out[j] = w
        total += w
    for j in range(n):
        out[j] = out[j] / total


@_jit
def _argmin(values: np.ndarray, n: int) -> int:
    """The first index of the smallest of values[:n] (n >= 1)."""
    best = 0
    for j in range(1, n):
        if values[j] < values[best]:
            best = j
    return best


@_jit
def recognizer_step(
    blocks: np.ndarray,
    n_samples: np.ndarray,
    prev_avg: np.ndarray,
    fresh: np.ndarray,
    phi: np.ndarray,
    y: np.ndarray,
    n_est: int,
    candidate: bool,
    cand_avg: float,
    streak: int,
    lam: float,
    delta_l: float,
    delta_u: float,
    max_predictors: int,
    promote_steps: int,
    sigma: float,
):
    """One `SituationRecognizer.step` on its state.

    blocks[:n_est] are the established predictors, blocks[n_est] the candidate where one is
    active (the caller makes sure slot n_est exists); n_samples their sample counts;
    prev_avg[:n_est] the averaged errors. Returns (code, case, selected, n_est, candidate,
    cand_avg, cand_err, streak, rows): rows is a new (3, n) array of the errors, averaged
    errors and posterior of the established predictors after the step. Only where code is
    OK are blocks and n_samples written.
    """
    k, d = fresh.shape
    n = n_est + (1 if candidate else 0)
    cap = blocks.shape[0]
    g = np.empty((max(n, 1), k))
    errors = np.empty(n_est + 1)
    avg = np.empty(n_est + 1)
    keep = 1.0 - lam

    # (a) a-priori errors of every predictor, then the averages.
    for j in range(n):
        errors[j] = e = _gains(blocks[j], phi, y, g[j])
        if j < n_est:
            avg[j] = keep * prev_avg[j] + lam * e
            if not math.isfinite(avg[j]):
                return OVERFLOW, 0, 0, n_est, candidate, cand_avg, 0.0, streak, np.empty((3, 0))
    cand_err = errors[n_est] if candidate else 0.0
    new_cand_avg = keep * cand_avg + lam * cand_err
    if not math.isfinite(new_cand_avg):
        return OVERFLOW, 0, 0, n_est, candidate, cand_avg, 0.0, streak, np.empty((3, 0))

    out = np.empty((k, d))
    slot = -1  # the slot that learns the sample, written only once its update is finite
    allocate = False
    new_candidate = candidate
    new_streak = streak
    new_n_est = n_est
    case = _IGNORE
    selected = 0
    if n_est == 0 and not candidate:  # (b) nothing yet: a first candidate
        slot, allocate = 0, True
        new_candidate, new_cand_avg, new_streak = True, delta_u, 0
        case, selected = _ALLOCATE, 0
    elif candidate:  # (c)
        j = _argmin(avg, n_est) if n_est else 0
        if n_est and avg[j] < delta_l:
            # an established situation is right after all: drop the candidate
            slot, selected = j, j
            new_candidate, new_streak = False, 0
            case = _ASSIMILATE
        else:
            slot, selected = n_est, n_est
            new_streak = streak + 1 if new_cand_avg < delta_l else 0
            case = _CANDIDATE
            if new_streak >= promote_steps:
                new_n_est = n_est + 1
                errors[n_est] = cand_err
                avg[n_est] = new_cand_avg
                new_candidate, new_streak = False, 0
    else:  # (d) the hypothesis tests on the best situation
        selected = _argmin(avg, n_est)
        best = avg[selected]
        if best < delta_l:  # case 1
            slot, case = selected, _ASSIMILATE
        elif best > delta_u:  # case 2
            if n_est < max_predictors:
                slot, allocate = n_est, True
                new_candidate, new_cand_avg, new_streak = True, best, 0
                case, selected = _ALLOCATE, n_est
            else:
                case = _CAPPED
        # case 3: ignored, nothing learns

    if slot >= 0:
        if allocate:
            gf = np.empty(k)
            _gains(fresh, phi, y, gf)
            ok = slot < cap and _downdate(fresh, phi, gf, out)
        else:
            ok = _downdate(blocks[slot], phi, g[slot], out)
        if not ok:
            return REJECTED, 0, 0, n_est, candidate, cand_avg, 0.0, streak, np.empty((3, 0))
        blocks[slot] = out
        n_samples[slot] = 1 if allocate else n_samples[slot] + 1

    rows = np.empty((3, new_n_est))
    for j in range(new_n_est):
        rows[0, j] = errors[j]
        rows[1, j] = avg[j]
    if new_n_est:
        _posterior_into(rows[1], new_n_est, sigma, rows[2])
    if not new_candidate:
        new_cand_avg, new_streak = 0.0, 0
    return OK, case, selected, new_n_est, new_candidate, new_cand_avg, cand_err, new_streak, rows


@_jit
def recognizer_infer(
    blocks: np.ndarray,
    prev_avg: np.ndarray,
    phi: np.ndarray,
    y: np.ndarray,
    n_est: int,
    lam: float,
    sigma: float,
):
    """`SituationRecognizer.infer`: the errors and averages of the established predictors,
    nothing learned. Returns (code, selected, rows), rows as in `recognizer_step`; selected
    is -1 where there is no predictor."""
    k = blocks.shape[1]
    g = np.empty(k)
    rows = np.empty((3, n_est))
    keep = 1.0 - lam
    for j in range(n_est):
        e = _gains(blocks[j], phi, y, g)
        a = keep * prev_avg[j] + lam * e
        if not math.isfinite(a):
            return OVERFLOW, -1, np.empty((3, 0))
        rows[0, j] = e
        rows[1, j] = a
    if n_est == 0:
        return OK, -1, rows
    _posterior_into(rows[1], n_est, sigma, rows[2])
    return OK, _argmin(rows[1], n_est), rows


# -- Q-learning (eqs. 7-9) and the goal switch's draw (eq. 10) ------------------------------


@_jit
def boltzmann_index(values: np.ndarray, s: int, beta: float, u: float) -> int:
    """The action drawn from exp(beta v) / sum exp(beta v) over row s of `values`, by the
    inverse CDF at the uniform draw u in [0, 1) (`qlearning._draw`'s arithmetic: weights
    exp(beta (v - max v)), their running sum, the first index whose sum exceeds u times the
    total). -1 where the row is not finite (the caller's numpy path decides then)."""
    n = values.shape[1]
    top = values[s, 0]
    for a in range(n):
        v = values[s, a]
        if not math.isfinite(v):
            return -1
        if v > top:
            top = v
    cdf = np.empty(n)
    total = 0.0
    for a in range(n):
        total += math.exp((values[s, a] - top) * beta)
        cdf[a] = total
    x = u * total
    for a in range(n):
        if cdf[a] > x:
            return a
    return n - 1


@_jit
def q_update(
    values: np.ndarray,
    s: int,
    a: int,
    r: float,
    s_next: int,
    terminal: bool,
    lr: float,
    gamma: float,
) -> float:
    """Eq. 7 in place: Q(s, a) += lr (r + gamma max_a' Q(s', a') - Q(s, a)), V(s') = 0 where
    the transition ended the episode; returns the TD error. A NaN in row s' propagates, as
    numpy's max does."""
    v_next = 0.0
    if not terminal:
        v_next = values[s_next, 0]
        for b in range(1, values.shape[1]):
            v = values[s_next, b]
            if v > v_next or v != v:
                v_next = v
                if v != v:
                    break
    q = values[s, a]
    td_error = r + gamma * v_next - q
    values[s, a] = q + lr * td_error
    return td_error


# -- the Follower's state cell (section 5.1) ----------------------------------------------------


@_jit
def _bins_below(edges: np.ndarray, x: float) -> int:
    """bisect_right(edges, x): how many edges are <= x (edges ascending)."""
    lo, hi = 0, edges.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if x < edges[mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo


@_jit
def state_cell(rho_edges: np.ndarray, alpha_edges: np.ndarray, rho: float, alpha: float) -> int:
    """`StateDiscretizer._index`: the flat cell of s = [rho, alpha] for finite rho >= 0 and
    alpha, alpha wrapped to [-pi, pi) first; bins closed on the left, rho past the last edge
    in the last bin."""
    two_pi = 2.0 * math.pi
    wrapped = (alpha + math.pi) % two_pi - math.pi  # Python's float modulo, as numba's
    if wrapped >= math.pi:
        wrapped -= two_pi
    n_rho = rho_edges.shape[0] - 1
    n_alpha = alpha_edges.shape[0] - 1
    i_rho = min(_bins_below(rho_edges, rho) - 1, n_rho - 1)
    i_alpha = min(max(_bins_below(alpha_edges, wrapped) - 1, 0), n_alpha - 1)
    return i_rho * n_alpha + i_alpha


@_jit
def q_update_at(
    values: np.ndarray,
    rho_edges: np.ndarray,
    alpha_edges: np.ndarray,
    rho: float,
    alpha: float,
    s: int,
    a: int,
    r: float,
    terminal: bool,
    lr: float,
    gamma: float,
) -> int:
    """A Follower's step of learning in one call: s' = `state_cell` of [rho, alpha], then
    `q_update` of Q(s, a) toward it; returns s'. The same arithmetic as the two calls."""
    s_next = state_cell(rho_edges, alpha_edges, rho, alpha)
    q_update(values, s, a, r, s_next, terminal, lr, gamma)
    return s_next


# -- MMRL's modules (Doya et al. 2002): soft responsibilities and weighted RLS -----------------


@_jit
def mmrl_step(
    blocks: np.ndarray,
    n_samples: np.ndarray,
    responsibility: np.ndarray,
    phi: np.ndarray,
    y: np.ndarray,
    alpha: float,
    sigma: float,
    floor: float,
    min_weight: float,
):
    """One step of `followers.mmrl.MMRLFollower`'s modules, stacked as blocks (M, k, d).

    Each module's a-priori error e_i; responsibilities lambda_i ∝ lambda_i^alpha
    exp(-e_i / (2 sigma^2)), floored and renormalised; every module with lambda_i >=
    min_weight learns the sample weighted by lambda_i: the recognizer's RLS downdate
    (`_downdate`) on sqrt(lambda_i) phi and sqrt(lambda_i) y. Returns (ok, blocks, n_samples,
    responsibility, selected), the arrays new (the inputs are not written); ok False where an
    update would not be finite, or where the responsibilities would not be (every error
    overflowed): the caller then refuses the step as a whole."""
    m, k, d = blocks.shape
    g = np.empty(k)
    log_r = np.empty(m)
    for i in range(m):
        e = _gains(blocks[i], phi, y, g)
        log_r[i] = alpha * math.log(responsibility[i]) - e / (2.0 * sigma**2)
    top = log_r[0]
    for i in range(1, m):
        if log_r[i] > top or log_r[i] != log_r[i]:
            top = log_r[i]
            if top != top:
                break
    r = np.empty(m)
    total = 0.0
    for i in range(m):
        r[i] = math.exp(log_r[i] - top)
        total += r[i]
    total2 = 0.0
    for i in range(m):
        v = r[i] / total
        if v < floor:  # np.maximum(r, floor): a NaN stays NaN
            v = floor
        r[i] = v
        total2 += v
    for i in range(m):
        r[i] = r[i] / total2
        # Every error overflowing to inf leaves no module ahead (-inf - -inf is NaN): refuse
        # the step rather than keep NaN responsibilities, which would stay NaN forever after.
        if not math.isfinite(r[i]):
            return False, blocks, n_samples, responsibility, 0

    new = blocks.copy()
    counts = n_samples.copy()
    sphi = np.empty(d)
    sy = np.empty(k - d)
    finite = True
    for i in range(m):
        if not r[i] >= min_weight:
            continue
        w = math.sqrt(r[i])
        for j in range(d):
            sphi[j] = w * phi[j]
        for j in range(k - d):
            sy[j] = w * y[j]
        _gains(blocks[i], sphi, sy, g)
        if not _downdate(blocks[i], sphi, g, new[i]):
            finite = False
        counts[i] += 1
    selected = 0
    for i in range(1, m):
        if r[i] > r[selected] or (r[i] != r[i] and r[selected] == r[selected]):
            selected = i
    return finite, new, counts, r, selected
