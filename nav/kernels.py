"""The per-step loops of the sensors, the map fusion and the observation as compiled kernels
(numba), for both sensor presets.

A step of the multi-modal environment reads a few hundred to a few thousand voxels per
sensor: small arrays, for which numpy's per-call cost, not arithmetic, sets the time. Each
kernel here replaces a chain of whole-array numpy passes over the same tables with one loop,
and computes the same numbers in the same order, so its outputs are bit-identical to the numpy
expressions it replaces (``tests/nav/test_kernels.py`` compares each kernel with them, and
``tests/nav/test_env_digest.py`` the environment's outputs with digests recorded before the
kernels existed).

``table1`` preset (:mod:`nav.sensors`, :mod:`nav.fusion`, :mod:`nav.env`):

* :func:`beam_first_stop`, :func:`line_of_sight` — the LiDAR's and vision's noise-free casts
  (memoised by the sensors per voxel and nearby moving obstacles);
* :func:`lidar_scan` — :meth:`nav.sensors.Lidar.measure` after the random draws: the range
  noise ``r = t + (t·N(0, 1))·sigma_rel``, dropouts ``u < p_drop``, each beam's end slot (the
  voxel behind the face nearest to the measured range, a binary search of the beam's exit
  distances) and the window's hit and pass-through counts;
* :func:`vision_labels` — :meth:`nav.sensors.Vision.measure`'s label flips ``(c + s) mod 3``,
  ``s = [u < p] + [u < p/2]``, and :data:`~nav.sensors.UNSEEN` where the line of sight is
  blocked;
* :func:`lidar_evidence`, :func:`vision_evidence`, :func:`squared_residuals` — the per-voxel
  terms of :meth:`nav.fusion.OccupancyFusion.update` (LiDAR's ``Z = n_hit / (n_hit +
  n_free)`` and evidence ``l_miss + (l_hit - l_miss) Z``; vision's evidence per label, the
  common support of the residuals and their squares);
* :func:`add_clamped` — :meth:`nav.fusion.OccupancyMap.add_sets`: ``L <- clamp(L + w l)``;
* :func:`gather_negated`, :func:`logistic_or_wall` — :meth:`nav.fusion.OccupancyMap.patch`,
  ``P = 1 / (1 + exp(-L))`` and 1 outside the grid, into a given array (the environment's:
  the observation's occupancy block);
* :func:`label_flags`, :func:`pose_block` — the observation's dynamic flags and pose block,
  written in place into the observation.

``realistic`` preset (:mod:`nav.sensors.realistic`):

* :func:`ray_first_stop`, :func:`ray_evidence` — a traversal table's noise-free cast and the
  endpoint evidence of its returned rays;
* :func:`lidar_returns`, :func:`camera_returns`, :func:`camera_semantics` — the spinning
  LiDAR's and the stereo camera's returns from their draws, and the camera's semantic layer.

What stays in numpy is what a loop would not reproduce bit for bit: the random draws (the
generators' streams), ``exp`` (numpy's own vectorised implementation) and the residuals' dot
products (BLAS's summation order). The kernels compile on first use and are cached beside
this module (``cache=True``).
"""

from __future__ import annotations

import numba
import numpy as np

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


@_jit
def lidar_scan(
    normal: np.ndarray,
    uniform: np.ndarray,
    t_first: np.ndarray,
    returned: np.ndarray,
    first: np.ndarray,
    range_noise_rel: float,
    dropout_prob: float,
    max_range: float,
    t_out_sorted: np.ndarray,
    row_shift: np.ndarray,
    row_start: np.ndarray,
    t_mid_flat: np.ndarray,
    valid_flat: np.ndarray,
    window_index_flat: np.ndarray,
    window_size: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One scan's measured ranges, dropouts and window counts from its random draws.

    Parameters
    ----------
    normal, uniform : ndarray of float, shape (N,)
        Standard normal and uniform [0, 1) draws, one of each per beam.
    t_first, returned, first : ndarray, shape (N,)
        Noise-free geometry per beam: stop distance [cells], whether it is a return, and its
        stopping slot (flat index into the (N, K) traversal table).
    range_noise_rel, dropout_prob, max_range : float
        ``sigma_rel``, ``p_drop`` and the range [cells].
    t_out_sorted : ndarray of float, shape (N K,)
        Exit distance of each slot [cells], row ``b`` shifted by ``row_shift[b]`` (increasing
        across rows; invalid slots padded at ``max_range + 2``).
    row_shift : ndarray of float, shape (N,); row_start : ndarray of int, shape (N,)
    t_mid_flat : ndarray of float, shape (N K,)
        Mid-point distance of each slot [cells] (``inf`` for invalid slots).
    valid_flat : ndarray of bool, shape (N K,)
    window_index_flat : ndarray of int, shape (N K,)
        Window index of each slot.
    window_size : int
        ``W``, the window's voxel count.

    Returns
    -------
    measured : ndarray of float, shape (N,)
        ``t + (t z) sigma_rel`` [cells].
    dropped : ndarray of bool, shape (N,)
        ``u < p_drop``.
    counts : ndarray of int64, shape (2 W,)
        Beams ending in each window voxel (first ``W``), passing through it (last ``W``).
    """
    n = normal.shape[0]
    k = t_out_sorted.shape[0] // n
    measured = np.empty(n)
    dropped = np.empty(n, dtype=np.bool_)
    counts = np.zeros(2 * window_size, dtype=np.int64)
    top = max_range + 1.0
    for b in range(n):
        t = t_first[b]
        r = t + (t * normal[b]) * range_noise_rel
        measured[b] = r
        drop = uniform[b] < dropout_prob
        dropped[b] = drop
        query = max(min(r, top), 0.0)
        key = query + row_shift[b]
        # first slot of row b whose shifted exit distance exceeds key (searchsorted "right";
        # every earlier row lies below key and every later row above it)
        lo, hi = row_start[b], row_start[b] + k
        while lo < hi:
            mid = (lo + hi) // 2
            if t_out_sorted[mid] <= key:
                lo = mid + 1
            else:
                hi = mid
        last = row_start[b] + k - 1
        containing = min(lo, last)
        end = containing + (1 if query >= t_mid_flat[containing] else 0)
        end = min(end, last)
        if returned[b] and not drop and valid_flat[end]:
            counts[window_index_flat[end]] += 1
        if drop:
            free_stop = row_start[b]
        elif returned[b]:
            free_stop = end
        else:
            free_stop = first[b]
        for slot in range(row_start[b], free_stop):
            counts[window_size + window_index_flat[slot]] += 1
    return measured, dropped, counts


@_jit
def vision_labels(
    truth: np.ndarray, seen: np.ndarray, uniform: np.ndarray, flip_prob: float, unseen: int
) -> np.ndarray:
    """Labels ``(c + [u < p] + [u < p/2]) mod 3`` of the true classes ``c`` (int8, shape
    (T,)) with uniform draws ``u``, and ``unseen`` where ``seen`` is false."""
    out = np.empty(truth.shape[0], dtype=np.int8)
    half = 0.5 * flip_prob
    for i in range(truth.shape[0]):
        if seen[i]:
            u = uniform[i]
            shift = (1 if u < flip_prob else 0) + (1 if u < half else 0)
            out[i] = (truth[i] + shift) % 3
        else:
            out[i] = unseen
    return out


@_jit
def lidar_evidence(
    occupied: np.ndarray,
    free: np.ndarray,
    l_hit: float,
    l_miss: float,
    base: int,
    window_offsets: np.ndarray,
    flat: np.ndarray,
    evidence: np.ndarray,
) -> int:
    """LiDAR's evidence over the ``m`` window voxels ``i`` it observed (``n_hit + n_free >
    0``), in window order, into ``flat[:m]`` (their flat map indices ``base +
    window_offsets[i]``) and ``evidence[:m]`` (log-odds ``l_miss + (l_hit - l_miss) n_hit /
    (n_hit + n_free)``); returns ``m``."""
    span = l_hit - l_miss
    m = 0
    for i in range(occupied.shape[0]):
        total = occupied[i] + free[i]
        if total != 0:
            flat[m] = base + window_offsets[i]
            evidence[m] = l_miss + span * (occupied[i] / total)
            m += 1
    return m


@_jit
def vision_evidence(
    labels: np.ndarray,
    evidence_per_code: np.ndarray,
    seen_per_code: np.ndarray,
    z_per_code: np.ndarray,
    vision_index: np.ndarray,
    occupied: np.ndarray,
    free: np.ndarray,
    base: int,
    map_offsets: np.ndarray,
    log_odds_flat: np.ndarray,
    flat: np.ndarray,
    out: np.ndarray,
) -> float:
    """Vision's per-target terms of the fusion update, label codes ``c = label + 1``.

    Writes, per target ``i``, its flat map index ``flat[i] = base + map_offsets[i]`` and, in
    the rows of ``out`` (float, (5, T)): its evidence ``evidence_per_code[c]``, its occupancy
    ``z_per_code[c]``, LiDAR's occupancy there ``n_hit / max(n_hit + n_free, 1)``, the common
    support ``seen_per_code[c] [n_hit + n_free > 0]`` (0/1) and the map's negated log-odds
    ``-L`` before the update (the argument of ``exp`` in ``P = 1 / (1 + exp(-L))``). Returns
    the support's size.
    """
    n = 0.0
    for i in range(labels.shape[0]):
        code = labels[i] + 1
        f = base + map_offsets[i]
        flat[i] = f
        out[0, i] = evidence_per_code[code]
        out[1, i] = z_per_code[code]
        v = vision_index[i]
        total = occupied[v] + free[v]
        out[2, i] = occupied[v] / max(total, 1)
        both = seen_per_code[code] * (1.0 if total > 0 else 0.0)
        out[3, i] = both
        n += both
        out[4, i] = -log_odds_flat[f]
    return n


@_jit
def squared_residuals(
    exp_neg: np.ndarray, z_lidar: np.ndarray, z_vision: np.ndarray, out: np.ndarray
) -> None:
    """``out[0] = (Z_l - P)^2`` and ``out[1] = (Z_v - P)^2`` per target, ``P = 1 / (1 +
    exp_neg)``."""
    for i in range(exp_neg.shape[0]):
        prob = 1.0 / (1.0 + exp_neg[i])
        d_l = z_lidar[i] - prob
        d_v = z_vision[i] - prob
        out[0, i] = d_l * d_l
        out[1, i] = d_v * d_v


@_jit
def add_clamped(
    log_odds_flat: np.ndarray,
    index_a: np.ndarray,
    weight_a: float,
    delta_a: np.ndarray,
    index_b: np.ndarray,
    weight_b: float,
    delta_b: np.ndarray,
    l_min: float,
    l_max: float,
) -> None:
    """``L[a] += w_a d_a``, then ``L[b] += w_b d_b`` (repeated indices accumulate), then every
    touched ``L`` clamped to ``[l_min, l_max]``, in place."""
    for j in range(index_a.shape[0]):
        log_odds_flat[index_a[j]] += weight_a * delta_a[j]
    for j in range(index_b.shape[0]):
        log_odds_flat[index_b[j]] += weight_b * delta_b[j]
    for j in range(index_a.shape[0]):
        i = index_a[j]
        log_odds_flat[i] = max(min(log_odds_flat[i], l_max), l_min)
    for j in range(index_b.shape[0]):
        i = index_b[j]
        log_odds_flat[i] = max(min(log_odds_flat[i], l_max), l_min)


@_jit
def gather_negated(
    log_odds_flat: np.ndarray, base: int, offsets: np.ndarray, out: np.ndarray
) -> None:
    """``out = -L[base + offsets]``: the argument of ``exp`` in ``P = 1 / (1 + exp(-L))``
    (``out``: float, shape (len(offsets),))."""
    for i in range(offsets.shape[0]):
        out[i] = -log_odds_flat[base + offsets[i]]


@_jit
def logistic_or_wall(
    exp_neg: np.ndarray, inside_flat: np.ndarray, base: int, offsets: np.ndarray, out: np.ndarray
) -> None:
    """``out = P = 1 / (1 + exp(-L))`` from ``exp_neg = exp(-L)``, and 1 where ``base +
    offsets`` lies outside the grid (the airspace boundary is a wall). ``out``: float64 or
    float32, shape (len(offsets),); float32 holds each probability rounded to nearest, as
    ``astype(np.float32)``."""
    for i in range(offsets.shape[0]):
        out[i] = 1.0 / (1.0 + exp_neg[i]) if inside_flat[base + offsets[i]] else 1.0


@_jit
def ray_first_stop(
    labels_flat: np.ndarray,
    materials_flat: np.ndarray,
    base: int,
    grid_offsets: np.ndarray,
    valid: np.ndarray,
    t_in: np.ndarray,
    free: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Noise-free cast of N rays over a (N, K) traversal table from the voxel at ``base``.

    Per ray: the first slot that is not ``free`` or not valid (0 if there is none, as
    ``argmax`` of all-false), its label (-1 for an invalid slot), its material and its entry
    distance ``t_in`` [cells].
    """
    n, k = grid_offsets.shape
    first = np.zeros(n, dtype=np.int64)
    label = np.empty(n, dtype=np.int8)
    material = np.empty(n, dtype=materials_flat.dtype)
    t_first = np.empty(n)
    for r in range(n):
        s = 0
        for j in range(k):
            if not valid[r, j] or labels_flat[base + grid_offsets[r, j]] != free:
                s = j
                break
        first[r] = s
        idx = base + grid_offsets[r, s]
        label[r] = labels_flat[idx] if valid[r, s] else -1
        material[r] = materials_flat[idx]
        t_first[r] = t_in[r, s]
    return first, label, material, t_first


@_jit
def ray_evidence(
    returned: np.ndarray,
    first: np.ndarray,
    measured: np.ndarray,
    l_hit: np.ndarray,
    l_free: np.ndarray,
    size: int,
    t_in_shifted: np.ndarray,
    t_in_flat: np.ndarray,
    window_flat: np.ndarray,
    span: float,
    max_q: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Per-voxel evidence of the returned rays of a (N, K) traversal table (the endpoint model
    of :mod:`nav.sensors.realistic`).

    A returned ray's measured distance ``q`` (clipped to ``[0, max_q]`` [cells]) ends it in the
    slot whose entry face is nearest ``q`` (no deeper than one slot past its true stop); that
    voxel gets ``l_hit`` of the ray, every slot before it ``l_free``. A voxel's evidence is the
    mean of its endpoint terms if any ray ended there, else the mean of its free terms. Sums
    run in ray order, then slot order (those of ``numpy.bincount``).

    Returns the evidence ``delta`` (float, (W,)) and which voxels were observed (bool, (W,)).
    """
    n = returned.shape[0]
    k = t_in_flat.shape[0] // n
    n_occ = np.zeros(size, dtype=np.int64)
    n_free = np.zeros(size, dtype=np.int64)
    s_occ = np.zeros(size)
    s_free = np.zeros(size)
    for r in range(n):
        if not returned[r]:
            continue
        q = min(max(measured[r], 0.0), max_q)
        key = q + r * span
        start = r * k
        lo, hi = start, start + k  # searchsorted "right" within row r (rows increase)
        while lo < hi:
            mid = (lo + hi) // 2
            if t_in_shifted[mid] <= key:
                lo = mid + 1
            else:
                hi = mid
        after = lo
        before = after - 1
        last = start + min(first[r] + 1, k - 1)
        after = min(after, last)
        nearer = abs(t_in_flat[after] - q) < abs(q - t_in_flat[before])
        end = after if (nearer and after > before) else min(before, last)
        w = window_flat[end]
        n_occ[w] += 1
        s_occ[w] += l_hit[r]
        for slot in range(start, end):
            w = window_flat[slot]
            n_free[w] += 1
            s_free[w] += l_free[r]
    delta = np.zeros(size)
    observed = np.zeros(size, dtype=np.bool_)
    for i in range(size):
        if n_occ[i] > 0:
            delta[i] = s_occ[i] / n_occ[i]
            observed[i] = True
        elif n_free[i] > 0:
            delta[i] = s_free[i] / n_free[i]
            observed[i] = True
    return delta, observed


@_jit
def label_flags(
    labels: np.ndarray, targets: np.ndarray, flag_index: np.ndarray, label: int, out: np.ndarray
) -> None:
    """Flags into ``out`` (float64 or float32, shape (n_flags,)): 1 at ``flag_index[j]``
    where ``labels[targets[j]] == label``, 0 elsewhere."""
    out[:] = 0.0
    for j in range(targets.shape[0]):
        if labels[targets[j]] == label:
            out[flag_index[j]] = 1.0


@_jit
def lidar_returns(
    echo: np.ndarray,
    r_true_m: np.ndarray,
    normal: np.ndarray,
    uniform: np.ndarray,
    dropout_prob: float,
    foggy: bool,
    weather_range_m: float,
    range_noise_m: float,
    cell_size_m: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """A spinning LiDAR's returns from its random draws (:class:`nav.sensors.SpinningLidar`).

    A beam returns if it has an echo, is not dropped (``u < p_drop``) and, in fog, its true
    range is within ``weather_range_m``; its measured range is ``(r + sigma N(0, 1)) / c``
    [cells]. Returns ``returned``, the measured ranges [cells], the ranges [m] (``nan``
    without a return) and the number of returns.
    """
    n = echo.shape[0]
    returned = np.empty(n, dtype=np.bool_)
    measured = np.empty(n)
    ranges = np.empty(n)
    count = 0
    for i in range(n):
        ret = echo[i] and not uniform[i] < dropout_prob
        if foggy and not r_true_m[i] <= weather_range_m:
            ret = False
        m = (r_true_m[i] + range_noise_m * normal[i]) / cell_size_m
        returned[i] = ret
        measured[i] = m
        ranges[i] = m * cell_size_m if ret else np.nan
        count += 1 if ret else 0
    return returned, measured, ranges, count


@_jit
def camera_returns(
    depth: np.ndarray,
    z_true_m: np.ndarray,
    sigma_z_m: np.ndarray,
    normal: np.ndarray,
    cos_axis: np.ndarray,
    max_range_m: float,
    cell_size_m: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """A stereo camera's depth returns from its normal draws (:class:`nav.sensors.StereoCamera`).

    Depth ``z = z_true + sigma_z N(0, 1)`` [m]; a ray with depth returns if ``0 < z <=
    max_range_m``; its range along the ray is ``z / cos / c`` [cells]. Returns ``returned``,
    the ranges [cells], the ranges [m] (``nan`` without a return) and the number of returns.
    """
    n = depth.shape[0]
    returned = np.empty(n, dtype=np.bool_)
    measured = np.empty(n)
    ranges = np.empty(n)
    count = 0
    for i in range(n):
        z = z_true_m[i] + sigma_z_m[i] * normal[i]
        ret = depth[i] and z > 0 and z <= max_range_m
        m = z / cos_axis[i] / cell_size_m
        returned[i] = ret
        measured[i] = m
        ranges[i] = m * cell_size_m if ret else np.nan
        count += 1 if ret else 0
    return returned, measured, ranges, count


@_jit
def camera_semantics(
    returned: np.ndarray,
    first: np.ndarray,
    dynamic: np.ndarray,
    uniform: np.ndarray,
    p_dynamic_label: np.ndarray,
    llr: np.ndarray,
    window_index: np.ndarray,
    delta: np.ndarray,
) -> np.ndarray:
    """The semantic layer of one frame: per window voxel, the mean log-likelihood ratio of the
    labels of the returned rays whose true stop lies there, counting a ray only if its point
    landed in that voxel (``delta > 0``); a ray's label is "dynamic" if ``u <
    p_dynamic_label[true class is dynamic]``. 0 where no label."""
    size = delta.shape[0]
    count = np.zeros(size, dtype=np.int64)
    total = np.zeros(size)
    for r in range(returned.shape[0]):
        if returned[r]:
            e = window_index[r, first[r]]
            if delta[e] > 0:
                label_dynamic = uniform[r] < p_dynamic_label[1 if dynamic[r] else 0]
                count[e] += 1
                total[e] += llr[1 if label_dynamic else 0]
    semantic = np.zeros(size)
    for i in range(size):
        if count[i] > 0:
            semantic[i] = total[i] / count[i]
    return semantic


@_jit
def pose_block(
    position_m: np.ndarray,
    cell_size_m: float,
    norm: np.ndarray,
    goal: np.ndarray,
    flight_level: float,
    out: np.ndarray,
    start: int,
) -> None:
    """The observation's pose block, ``out[start:start + 7]``: with the estimated voxel
    coordinates ``p = position / c - 0.5`` and ``n = max(size - 1, 1)`` per axis, position
    ``clip(p / n, 0, 1)``, goal vector ``clip((goal - p) / n, -1, 1)`` and height ``clip((p_z -
    z_f) / n_z, -1, 1)`` (each clip as Python's ``min(max(v, lo), hi)``)."""
    for i in range(3):
        p = position_m[i] / cell_size_m - 0.5
        out[start + i] = _clip(p / norm[i], 0.0, 1.0)
        out[start + 3 + i] = _clip((goal[i] - p) / norm[i], -1.0, 1.0)
    z = position_m[2] / cell_size_m - 0.5
    out[start + 6] = _clip((z - flight_level) / norm[2], -1.0, 1.0)


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _clip(v: float, lo: float, hi: float) -> float:
    """``min(max(v, lo), hi)`` with Python's semantics (the first argument unless the second is
    strictly greater, resp. smaller)."""
    if lo > v:
        v = lo
    if hi < v:
        v = hi
    return v


@_jit
def beam_first_stop(
    labels_flat: np.ndarray,
    base: int,
    grid_offsets: np.ndarray,
    valid: np.ndarray,
    is_target: np.ndarray,
    t_in: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Noise-free LiDAR cast over an (N, K) traversal table from the voxel at ``base``
    (:class:`nav.sensors.Lidar`).

    Per beam: the flat slot ``b K + j`` of its first slot that is not free or not valid (``j =
    0`` if there is none, as ``argmax`` of all-false), whether that slot is a valid one whose
    label is a target (``is_target[label]``: a return), and its entry distance ``t_in``
    [cells].
    """
    n, k = grid_offsets.shape
    first = np.empty(n, dtype=np.int64)
    returned = np.empty(n, dtype=np.bool_)
    t_first = np.empty(n)
    for b in range(n):
        j_stop = 0
        for j in range(k):
            if not valid[b, j] or labels_flat[base + grid_offsets[b, j]] != 0:
                j_stop = j
                break
        first[b] = b * k + j_stop
        returned[b] = valid[b, j_stop] and is_target[labels_flat[base + grid_offsets[b, j_stop]]]
        t_first[b] = t_in[b, j_stop]
    return first, returned, t_first


@_jit
def line_of_sight(
    labels_flat: np.ndarray,
    base: int,
    los_offsets: np.ndarray,
    los_valid: np.ndarray,
    target_offsets: np.ndarray,
    free: int,
    outside: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free view from the voxel at ``base`` (:class:`nav.sensors.Vision`): per target,
    whether it is seen (no non-``free`` voxel on its line of sight, ``los_offsets`` (T, L)
    where ``los_valid``, and not ``outside`` the grid) and its true label."""
    t, width = los_offsets.shape
    seen = np.empty(t, dtype=np.bool_)
    truth = np.empty(t, dtype=labels_flat.dtype)
    for i in range(t):
        label = labels_flat[base + target_offsets[i]]
        truth[i] = label
        clear = label != outside
        j = 0
        while clear and j < width:
            if los_valid[i, j] and labels_flat[base + los_offsets[i, j]] != free:
                clear = False
            j += 1
        seen[i] = clear
    return seen, truth
