"""The numba kernels of ``kernel.py`` (imported by ``kernel.enabled()``, compiled once and
cached beside this file). Each one's arithmetic follows the numpy code it replaces, in order."""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from telldrive.driving.fast import vehicles as fast_vehicles


@intrinsic
def fma(typingctx: Any, a: Any, b: Any, c: Any) -> Any:
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        d = ir.DoubleType()
        fn = builder.module.declare_intrinsic("llvm.fma", [d], ir.FunctionType(d, [d, d, d]))
        return builder.call(fn, args)

    return sig, codegen


jit = numba.njit(cache=True, nogil=True, error_model="numpy")


@jit
def dot2(a0: float, a1: float, b0: float, b1: float, use_fma: bool) -> float:
    # numpy's DOUBLE_dot: sum = 0.; sum += cblas_ddot(...) (so -0.0 becomes +0.0)
    if use_fma:
        return 0.0 + fma(a1, b1, 0.0 + a0 * b0)  # type: ignore[call-arg]
    return 0.0 + (a0 * b0 + a1 * b1)


@jit
def dots(a: Any, b: Any, use_fma: bool, out: Any) -> None:
    for k in range(a.shape[0]):
        out[k] = dot2(a[k, 0], a[k, 1], b[k, 0], b[k, 1], use_fma)


@jit
def wrap_to_pi(x: float) -> float:
    return ((x + np.pi) % (2 * np.pi)) - np.pi


@jit
def straight(
    px: Any,
    py: Any,
    start: Any,
    dirv: Any,
    lat: Any,
    heading: Any,
    cols: Any,
    use_fma: bool,
    s: Any,
    r: Any,
    h: Any,
) -> None:
    """s, lateral and heading of n points on the straight (and sine) lanes, written to
    their columns ``cols`` of (n, L) arrays (the sine term is numpy's, after)."""
    for n in range(px.shape[0]):
        for k in range(start.shape[0]):
            c = cols[k]
            dx = px[n] - start[k, 0]
            dy = py[n] - start[k, 1]
            s[n, c] = dot2(dx, dy, dirv[k, 0], dirv[k, 1], use_fma)
            r[n, c] = dot2(dx, dy, lat[k, 0], lat[k, 1], use_fma)
            h[n, c] = heading[k]


@jit
def circle(
    px: Any,
    py: Any,
    center: Any,
    radius: Any,
    phase0: Any,
    cdir: Any,
    cols: Any,
    phi_raw: Any,
    use_fma: bool,
    s: Any,
    r: Any,
    h: Any,
) -> None:
    """s, lateral and heading of n points on the circular lanes (columns ``cols``), from
    numpy's ``arctan2(dy, dx)`` (n, C)."""
    for n in range(px.shape[0]):
        for k in range(center.shape[0]):
            c = cols[k]
            dx = px[n] - center[k, 0]
            dy = py[n] - center[k, 1]
            phi = phase0[k] + wrap_to_pi(phi_raw[n, k] - phase0[k])
            rad = np.sqrt(dot2(dx, dy, dx, dy, use_fma))
            sk = cdir[k] * (phi - phase0[k]) * radius[k]
            s[n, c] = sk
            r[n, c] = cdir[k] * (radius[k] - rad)
            h[n, c] = cdir[k] * sk / radius[k] + phase0[k] + np.pi / 2 * cdir[k]


@jit
def closest(
    s: Any,
    r: Any,
    length: Any,
    lane_heading: Any,
    heading: Any,
    use_heading: bool,
    out: Any,
) -> None:
    """``argmin`` over the lanes of upstream's ``distance_with_heading`` (n, L): numpy's
    argmin (the first smallest; a NaN wins at once)."""
    for n in range(s.shape[0]):
        best = np.inf
        at = 0
        for k in range(s.shape[1]):
            sk = s[n, k]
            d = abs(r[n, k]) + max(sk - length[k], 0.0) + max(0.0 - sk, 0.0)
            if use_heading:
                d = d + 1.0 * abs(wrap_to_pi(heading[n] - lane_heading[n, k]))
            if d != d:
                at = k
                break
            if k == 0 or d < best:
                best = d
                at = k
        out[n] = at


@jit
def on_lanes(
    s: Any, r: Any, searchable: Any, on_lateral: Any, on_low: Any, on_high: Any, on: Any
) -> None:
    """upstream's ``on_lane(margin=1)`` of every slot on every lane: (n, L)."""
    for n in range(s.shape[0]):
        if not searchable[n]:
            for k in range(s.shape[1]):
                on[n, k] = False
            continue
        for k in range(s.shape[1]):
            sk = s[n, k]
            on[n, k] = abs(r[n, k]) <= on_lateral[k] and sk >= on_low[k] and sk < on_high[k]


@jit
def fronts(s: Any, on: Any, lane: Any, out: Any) -> None:
    """``neighbour_vehicles(i, lane[e, i])[0]`` of every slot: among the other slots on
    the lane the smallest s >= s_i, the last of equal ones; -1: none. s, on: (E, V, L)."""
    E, V = lane.shape
    for e in range(E):
        for i in range(V):
            c = lane[e, i]
            si = s[e, i, c]
            best = np.inf
            at = -1
            for j in range(V):
                if j == i or not on[e, j, c]:
                    continue
                q = s[e, j, c]
                if si <= q and q <= best:
                    best = q
                    at = j
            out[e, i] = at


@jit
def idm_free(speed: Any, target_speed: Any, limit: Any, out: Any) -> None:
    """IDM's ``base`` before the power: max(speed, 0) / |not_zero(clipped target)|."""
    E, V = speed.shape
    for e in range(E):
        for i in range(V):
            target = target_speed[e, i]
            lim = limit[e, i]
            if lim == lim:  # np.clip(target, 0, limit)
                if target < 0:
                    target = 0.0
                if target > lim:
                    target = lim
            nz = target
            if not abs(nz) > 1e-2:
                nz = 1e-2 if nz >= 0 else -1e-2
            v = speed[e, i]
            out[e, i] = (0.0 if v < 0 else v) / abs(nz)


@jit
def idm_own(
    powered: Any,
    amax: Any,
    vehicle: Any,
    front: Any,
    lane: Any,
    s: Any,
    speed: Any,
    cosh: Any,
    sinh: Any,
    dist_wanted: Any,
    time_wanted: Any,
    ab_sqrt2: Any,
    use_fma: bool,
    out: Any,
) -> None:
    """``v.acceleration(v, front_vehicle=front[e, i])`` of every slot, from the power
    (numpy's) of its free-road term."""
    E, V = speed.shape
    for e in range(E):
        for i in range(V):
            acc = amax[e, i] * (1 - powered[e, i])
            f = front[e, i]
            if vehicle[e, i] and f >= 0:
                c = lane[e, i]
                d = s[e, f, c] - s[e, i, c]
                vi, vf = speed[e, i], speed[e, f]
                dv = dot2(
                    vi * cosh[e, i] - vf * cosh[e, f],
                    vi * sinh[e, i] - vf * sinh[e, f],
                    cosh[e, i],
                    sinh[e, i],
                    use_fma,
                )
                d_star = dist_wanted[e, i] + vi * time_wanted[e, i] + vi * dv / ab_sqrt2[e, i]
                if not abs(d) > 1e-2:
                    d = 1e-2 if d >= 0 else -1e-2
                g = d_star / d
                acc = acc - amax[e, i] * (g * g)
            out[e, i] = acc


@jit
def _push(out: Any, count: int, a: int, b: int, c: int) -> Any:
    """Row ``count`` of a growing (rows, 3) index array set to (a, b, c); the array (grown)."""
    if count == out.shape[0]:
        grown = np.empty((max(8, 2 * count), 3), dtype=np.intp)
        grown[:count] = out[:count]
        out = grown
    out[count, 0] = a
    out[count, 1] = b
    out[count, 2] = c
    return out


@jit
def near_pairs(
    px: Any, py: Any, diag: Any, speed: Any, vehicle: Any, valid: Any, dt: float, use_fma: bool
) -> Any:
    """The pairs (e, i < j) that upstream's sphere pre-check does not rule out, in
    ``np.nonzero`` order: i a vehicle, j any valid object."""
    E, V = px.shape
    out = np.empty((0, 3), dtype=np.intp)
    count = 0
    for e in range(E):
        for i in range(V):
            if not vehicle[e, i]:
                continue
            for j in range(i + 1, V):
                if not valid[e, j]:
                    continue
                dx = px[e, j] - px[e, i]
                dy = py[e, j] - py[e, i]
                dist = np.sqrt(dot2(dx, dy, dx, dy, use_fma))
                reach = (diag[e, i] + diag[e, j]) / 2 + speed[e, i] * dt
                if not dist > reach:
                    out = _push(out, count, e, i, j)
                    count += 1
    return out[:count]


#: ``np.clip`` of one element as upstream's scalar call (NaN passes), compiled
clip = jit(fast_vehicles.clip)


@jit
def not_zero(x: float) -> float:
    if abs(x) > 1e-2:
        return x
    return 1e-2 if x >= 0 else -1e-2


@jit
def steer_a(
    s: Any,
    r: Any,
    tgt: Any,
    speed: Any,
    tau: Any,
    kp_lat: Any,
    lane_next: Any,
    arg: Any,
    speed_nz: Any,
) -> None:
    """``steering_control(target_lane_index)`` up to its first arcsin (numpy's, after)."""
    E, V = speed.shape
    for e in range(E):
        for i in range(V):
            c = tgt[e, i]
            v = speed[e, i]
            lane_next[e, i] = s[e, i, c] + v * tau[e, i]
            nz = not_zero(v)
            speed_nz[e, i] = nz
            arg[e, i] = clip(-kp_lat[e, i] * r[e, i, c] / nz, -1.0, 1.0)


@jit
def steer_b(
    future_heading: Any,
    heading_command: Any,
    heading: Any,
    kp_heading: Any,
    length: Any,
    speed_nz: Any,
    arg: Any,
) -> None:
    """From the first arcsin to the second one's argument."""
    E, V = heading.shape
    for e in range(E):
        for i in range(V):
            ref = future_heading[e, i] + clip(heading_command[e, i], -np.pi / 4, np.pi / 4)
            rate = kp_heading[e, i] * wrap_to_pi(ref - heading[e, i])
            arg[e, i] = clip(length[e, i] / 2 / speed_nz[e, i] * rate, -1.0, 1.0)


@jit
def act_finish(
    steering: Any,
    max_steer: Any,
    acc: Any,
    acc_max: Any,
    controlled: Any,
    kp_a: Any,
    target_speed: Any,
    speed: Any,
    acting: Any,
    steer_out: Any,
    acc_out: Any,
) -> None:
    """The steering's clip, the acceleration's clip, the controlled vehicle's speed control,
    stored where the vehicle acts."""
    E, V = speed.shape
    for e in range(E):
        for i in range(V):
            if not acting[e, i]:
                continue
            m = max_steer[e, i]
            steer_out[e, i] = clip(steering[e, i], -m, m)
            if controlled[e, i]:
                acc_out[e, i] = kp_a[e, i] * (target_speed[e, i] - speed[e, i])
            else:
                a = acc_max[e, i]
                acc_out[e, i] = clip(acc[e, i], -a, a)


@jit
def _minimum(a: float, b: float) -> float:
    if a != a or b != b:
        return a + b  # NaN, as np.minimum
    return a if a <= b else b


@jit
def _maximum(a: float, b: float) -> float:
    if a != a or b != b:
        return a + b
    return a if a >= b else b


@jit
def step_a(
    steer: Any,
    acc: Any,
    crashed: Any,
    speed: Any,
    max_speed: Any,
    min_speed: Any,
    idm: Any,
    timer: Any,
    dt: float,
) -> None:
    """``Vehicle.step``'s clipping of the action (in place) and the IDM timers."""
    E, V = speed.shape
    for e in range(E):
        for i in range(V):
            if idm[e, i]:
                timer[e, i] = timer[e, i] + dt
            v = speed[e, i]
            a = acc[e, i]
            if crashed[e, i]:
                steer[e, i] = 0.0
                a = -1.0 * v
            if v > max_speed[e, i]:
                a = _minimum(a, 1.0 * (max_speed[e, i] - v))
            elif v < min_speed[e, i]:
                a = _maximum(a, 1.0 * (min_speed[e, i] - v))
            acc[e, i] = a


@jit
def step_b(
    px: Any,
    py: Any,
    heading: Any,
    speed: Any,
    acc: Any,
    sin_beta: Any,
    cos_angle: Any,
    sin_angle: Any,
    length: Any,
    vehicle: Any,
    has_impact: Any,
    impact: Any,
    crashed: Any,
    dt: float,
) -> None:
    """The kinematic bicycle model's update of every vehicle (in place), from numpy's
    trigonometric values; an impact moves the vehicle and crashes it."""
    E, V = speed.shape
    for e in range(E):
        for i in range(V):
            if not vehicle[e, i]:
                if has_impact[e, i]:
                    crashed[e, i] = True
                    has_impact[e, i] = False
                continue
            v = speed[e, i]
            x = px[e, i] + v * cos_angle[e, i] * dt
            y = py[e, i] + v * sin_angle[e, i] * dt
            if has_impact[e, i]:
                x = x + impact[e, i, 0]
                y = y + impact[e, i, 1]
                crashed[e, i] = True
                has_impact[e, i] = False
            px[e, i] = x
            py[e, i] = y
            heading[e, i] = heading[e, i] + v * sin_beta[e, i] / (length[e, i] / 2) * dt
            speed[e, i] = v + acc[e, i] * dt


@jit
def route_walk(s: Any, lengths: Any, k: Any) -> None:
    """``positions_along_route``'s walk: each s moves to the next lane of the route while it is
    past the lane's length (the same subtractions in the same order), in place; k: the lane."""
    last = lengths.shape[0] - 1
    for n in range(s.shape[0]):
        step = 0
        v = s[n]
        while step < last and v > lengths[step]:
            v = v - lengths[step]
            step += 1
        s[n] = v
        k[n] = step


@jit
def route_args(s: Any, k: Any, kind: Any, a: Any, b: Any, c: Any, arg: Any) -> None:
    """The argument of each point's trigonometric call: sine lanes ``puls * s + phase``
    (a=puls, c=phase), circular lanes ``direction * s / radius + phase`` (a=direction,
    b=radius, c=phase); 0 on straight lanes."""
    for n in range(s.shape[0]):
        j = k[n]
        if kind[j] == 1:
            arg[n] = a[j] * s[n] + c[j]
        elif kind[j] == 2:
            arg[n] = a[j] * s[n] / b[j] + c[j]
        else:
            arg[n] = 0.0


@jit
def route_points(
    s: Any,
    k: Any,
    kind: Any,
    origin: Any,
    dirv: Any,
    lat: Any,
    amp: Any,
    cdir: Any,
    radius: Any,
    cos_arg: Any,
    sin_arg: Any,
    lateral: float,
    out: Any,
) -> None:
    """``lane.position(s, lateral)`` of each point on its lane, as upstream evaluates it:
    straight ``start + s * direction + lateral * direction_lateral``, sine the same with
    ``lateral + amplitude * sin(.)``, circular ``center + (radius - lateral * direction) *
    (cos, sin)`` (origin: start or center)."""
    for n in range(s.shape[0]):
        j = k[n]
        if kind[j] == 2:
            rad = radius[j] - lateral * cdir[j]
            out[n, 0] = origin[j, 0] + rad * cos_arg[n]
            out[n, 1] = origin[j, 1] + rad * sin_arg[n]
            continue
        lt = lateral
        if kind[j] == 1:
            lt = lateral + amp[j] * sin_arg[n]
        sn = s[n]
        out[n, 0] = origin[j, 0] + sn * dirv[j, 0] + lt * lat[j, 0]
        out[n, 1] = origin[j, 1] + sn * dirv[j, 1] + lt * lat[j, 1]


@jit
def first_conflict(e_pts: Any, o_pts: Any, width: float) -> Any:
    """``find_conflict``'s search: the first ego point i (then other point j) closer than
    ``width`` (d = sqrt(dx * dx + dy * dy)), and the argmin of d along the other's first point
    (i > 0, j == 0) or the ego's first point (i == 0, j > 0); (-1, -1, -1): none."""
    n, m = e_pts.shape[0], o_pts.shape[0]
    for i in range(n):
        for j in range(m):
            dx = e_pts[i, 0] - o_pts[j, 0]
            dy = e_pts[i, 1] - o_pts[j, 1]
            if np.sqrt(dx * dx + dy * dy) < width:
                at = 0
                if i > 0 and j == 0:
                    best = np.inf
                    for r in range(n):
                        dx = e_pts[r, 0] - o_pts[0, 0]
                        dy = e_pts[r, 1] - o_pts[0, 1]
                        d = np.sqrt(dx * dx + dy * dy)
                        if d != d:
                            at = r
                            break
                        if r == 0 or d < best:
                            best, at = d, r
                elif i == 0 and j > 0:
                    best = np.inf
                    for r in range(m):
                        dx = e_pts[0, 0] - o_pts[r, 0]
                        dy = e_pts[0, 1] - o_pts[r, 1]
                        d = np.sqrt(dx * dx + dy * dy)
                        if d != d:
                            at = r
                            break
                        if r == 0 or d < best:
                            best, at = d, r
                return i, j, at
    return -1, -1, -1


@jit
def predict_walk(table: Any, count: Any, length: Any, s: Any, k: Any) -> None:
    """``_predictions``' walk along each vehicle's route (table: its lane columns, count: how
    many), in place: s past a lane's length moves on to the next one, as in the numpy loop."""
    n, times = s.shape
    for v in range(n):
        last = count[v] - 1
        for t in range(times):
            step = 0
            x = s[v, t]
            while step < last and x > length[table[v, step]]:
                x = x - length[table[v, step]]
                step += 1
            s[v, t] = x
            k[v, t] = table[v, step]


@jit
def close_pairs(pos: Any, length: Any, use_fma: bool) -> Any:
    """The pairs (i < j, t) whose predicted positions are not farther apart than i's length
    (``~(norm(p_j - p_i) > L_i)``), in ``np.nonzero`` order; pos: (n, T, 2)."""
    n, times = pos.shape[0], pos.shape[1]
    out = np.empty((0, 3), dtype=np.intp)
    count = 0
    for i in range(n):
        for j in range(i + 1, n):
            for t in range(times):
                dx = pos[j, t, 0] - pos[i, t, 0]
                dy = pos[j, t, 1] - pos[i, t, 1]
                if not np.sqrt(dot2(dx, dy, dx, dy, use_fma)) > length[i]:
                    out = _push(out, count, i, j, t)
                    count += 1
    return out[:count]


@jit
def _gap_on_axes(
    cx1: float,
    cy1: float,
    h1: float,
    l1: float,
    w1: float,
    cx2: float,
    cy2: float,
    h2: float,
    l2: float,
    w2: float,
) -> bool:
    """Whether the two rectangles are apart by more than 1e-6 along one of their 4 axes."""
    c1, s1, c2, s2 = np.cos(h1), np.sin(h1), np.cos(h2), np.sin(h2)
    for a in range(4):
        if a == 0:
            ax, ay = c1, s1
        elif a == 1:
            ax, ay = c2, s2
        elif a == 2:
            ax, ay = -s1, c1
        else:
            ax, ay = -s2, c2
        r1 = l1 / 2 * abs(c1 * ax + s1 * ay) + w1 / 2 * abs(-s1 * ax + c1 * ay)
        r2 = l2 / 2 * abs(c2 * ax + s2 * ay) + w2 / 2 * abs(-s2 * ax + c2 * ay)
        p1 = cx1 * ax + cy1 * ay
        p2 = cx2 * ax + cy2 * ay
        if max(p2 - r2 - (p1 + r1), p1 - r1 - (p2 + r2)) > 1e-6:
            return True
    return False


@jit
def rectangles_may_meet(
    pos: Any, heading: Any, pairs: Any, length: Any, width: Any, keep: Any
) -> None:
    """``Batch._rectangles_may_meet`` (a filter with a margin: False only where upstream's
    rectangle test of the regulation's 1.5 L x 0.9 W rectangles cannot be true, both ways)."""
    for p in range(pairs.shape[0]):
        i, j, t = pairs[p, 0], pairs[p, 1], pairs[p, 2]
        x1, y1, x2, y2 = pos[i, t, 0], pos[i, t, 1], pos[j, t, 0], pos[j, t, 1]
        h1, h2 = heading[i, t], heading[j, t]
        l1, l2 = 1.5 * length[i], 1.5 * length[j]
        w1, w2 = 0.9 * width[i], 0.9 * width[j]
        first = _gap_on_axes(x1, y1, h1, l1, w1, x2, y2, -h2, l2, w2)
        second = _gap_on_axes(x2, y2, h2, l2, w2, x1, y1, -h1, l1, w1)
        keep[p] = not (first and second)


@jit
def route_headings(
    k: Any, kind: Any, heading: Any, cdir: Any, arg: Any, atan: Any, out: Any
) -> None:
    """``lane.heading_at(s)`` of each point on its lane: straight the lane's heading, sine that
    plus numpy's ``arctan(amplitude * pulsation * cos(.))``, circular ``phi + pi / 2 * dir``."""
    for n in range(k.shape[0]):
        j = k[n]
        if kind[j] == 0:
            out[n] = heading[j]
        elif kind[j] == 1:
            out[n] = heading[j] + atan[n]
        else:
            out[n] = arg[n] + np.pi / 2 * cdir[j]
