"""Compiled core of PIBT (Okumura et al., AIJ 2022) as LaCAM uses it: one configuration step
with priority inheritance and backtracking, under LaCAM's constraints (some agents' next cells
fixed in advance), with the swap operation of "Engineering LaCAM*" (Okumura, AAMAS 2024) for
agents that must pass each other in a corridor.

numba-jitted: PIBT is sequential by nature (each agent's choice depends on the ones before
it), so it cannot be vectorized over agents; compiled, one step for 128 agents takes
microseconds. Vertices are flat cell ids r * W + c; -1 means none. `nbrs` is
`sigma.grid.neighbour_table`'s, `cand` and `prefs` have `N_ACTIONS` columns.
"""

from __future__ import annotations

from numba import njit, uint64

from sigma.grid.rules import N_MOVES

_GOLDEN = uint64(0x9E3779B97F4A7C15)
_MIX1 = uint64(0xBF58476D1CE4E5B9)
_MIX2 = uint64(0x94D049BB133111EB)


@njit(cache=True, inline="always")
def _tie(seed, v):
    """Deterministic uniform [0, 1) tie-breaker for vertex v in the call seeded `seed`."""
    z = uint64(seed) + uint64(v + 1) * _GOLDEN
    z = (z ^ (z >> uint64(30))) * _MIX1
    z = (z ^ (z >> uint64(27))) * _MIX2
    z = z ^ (z >> uint64(31))
    return float(z >> uint64(11)) * (1.0 / 9007199254740992.0)


@njit(cache=True)
def _ways_on(x, back, nbrs, degree, occ_now, goals):
    """Ways on from x for an agent arriving from `back`: (count, one of them). A dead-end cell
    held by an agent on its own goal is no way on: that agent need not move."""
    count = 0
    way = -1
    for d in range(N_MOVES):
        u = nbrs[x, d]
        if u < 0 or u == back:
            continue
        a = occ_now[u]
        if degree[u] == 1 and a != -1 and goals[a] == u:
            continue
        count += 1
        way = u
    return count, way


@njit(cache=True)
def _swap_required(p, q, a, b, nbrs, degree, occ_now, goals, dist):
    """Would pushing q (at b) with p (at a, heading for b) end with q needing to get back past
    p? Pushing is followed along the corridor while p still gains; a branch on the way lets q
    step aside, so no swap is needed there."""
    while dist[p, b] < dist[p, a]:
        count, way = _ways_on(b, a, nbrs, degree, occ_now, goals)
        if count >= 2:
            return False
        if count == 0:
            break
        a, b = b, way
    return dist[q, a] < dist[q, b] and (dist[p, a] == 0 or dist[p, b] < dist[p, a])


@njit(cache=True)
def _swap_possible(ahead, behind, nbrs, degree, occ_now, goals):
    """Can the agent at `behind`, backing away from `ahead` with the other in tow, reach a
    branch where the two can pass?"""
    a, b = ahead, behind
    for _ in range(nbrs.shape[0]):
        count, way = _ways_on(b, a, nbrs, degree, occ_now, goals)
        if count >= 2:
            return True
        if count == 0:
            return False
        a, b = b, way
        if b == behind:
            return False  # went round a loop
    return False


@njit(cache=True)
def _swap_partner(i, v, u0, q_to, occ_now, nbrs, degree, goals, dist):
    """The agent i should back away with (pulling it into v), or -1. u0 is i's first choice."""
    if u0 == v:
        return -1
    j = occ_now[u0]
    if j != -1 and q_to[j] == -1 and _swap_required(i, j, v, u0, nbrs, degree, occ_now, goals,
                                                    dist):
        if _swap_possible(u0, v, nbrs, degree, occ_now, goals):
            return j  # j is in my way and needs to get past me
    for d in range(N_MOVES):
        u = nbrs[v, d]
        if u < 0 or u == u0:
            continue
        k = occ_now[u]
        if k == -1:
            continue
        # k behind me would push me along past where I need to be: let k go first.
        if _swap_required(k, i, v, u0, nbrs, degree, occ_now, goals, dist) and _swap_possible(
            u0, v, nbrs, degree, occ_now, goals
        ):
            return k
    return -1


@njit(cache=True)
def _closes_cycle(a, b, q_from, q_to, occ_now):
    """Would agent a moving into agent b's cell close a rotation? Follow b's decided move, the
    move of the agent in the cell b goes to, and so on: a cycle when the walk comes back to a."""
    x = b
    for _ in range(q_from.shape[0]):
        w = q_to[x]
        if w < 0 or w == q_from[x]:
            return False  # undecided or staying: the chain ends here
        y = occ_now[w]
        if y == -1:
            return False
        if y == a:
            return True
        x = y
    return False


@njit(cache=True)
def _plan_agent(i, q_from, q_to, occ_now, occ_next, nbrs, dist, seed, cand, degree, goals, swap,
                rotations, prefs, swap_agents):
    """PIBT's funcPIBT: give agent i a next vertex, pushing the agent there if needed.

    Candidates are i's own row of `prefs` (vertices in order of preference, -1 after the last)
    when `prefs` has rows, otherwise its cell and free neighbours by distance to goal. The swap
    operation applies to i when `swap` and (`swap_agents` is empty or `swap_agents[i]`).
    Returns False when i had to stay put because every option was taken.
    """
    v = q_from[i]
    k = 0
    if prefs.shape[0] > 0:
        for a in range(prefs.shape[1]):
            u = prefs[i, a]
            if u < 0:
                break
            cand[i, k] = u
            k += 1
    else:
        for d in range(N_MOVES):
            u = nbrs[v, d]
            if u >= 0:
                cand[i, k] = u
                k += 1
        cand[i, k] = v
        k += 1
        # Insertion sort of the (at most 5) candidates by distance to goal, ties at random.
        for a in range(1, k):
            u = cand[i, a]
            key = dist[i, u] + _tie(seed, u)
            b = a - 1
            while b >= 0 and dist[i, cand[i, b]] + _tie(seed, cand[i, b]) > key:
                cand[i, b + 1] = cand[i, b]
                b -= 1
            cand[i, b + 1] = u
    partner = -1
    if swap and k > 0 and (swap_agents.shape[0] == 0 or swap_agents[i]):
        partner = _swap_partner(i, v, cand[i, 0], q_to, occ_now, nbrs, degree, goals, dist)
        if partner != -1:  # back away: try the options in reverse
            for a in range(k // 2):
                cand[i, a], cand[i, k - 1 - a] = cand[i, k - 1 - a], cand[i, a]
    for a in range(k):
        u = cand[i, a]
        if occ_next[u] != -1:
            continue  # someone already goes there
        j = occ_now[u]
        if j != -1 and q_to[j] == v:
            continue  # j comes to my cell: that would be a swap
        if not rotations and j != -1 and j != i and q_to[j] != -1 and \
                _closes_cycle(i, j, q_from, q_to, occ_now):
            continue  # a cycle of agents each entering the next one's cell
        occ_next[u] = i
        q_to[i] = u
        if j != -1 and u != v and q_to[j] == -1 and not _plan_agent(
            j, q_from, q_to, occ_now, occ_next, nbrs, dist, seed, cand, degree, goals, swap,
            rotations, prefs, swap_agents
        ):
            continue  # j could not make way; try my next option
        if a == 0 and partner != -1 and q_to[partner] == -1 and occ_next[v] == -1:
            q_to[partner] = v  # pull the partner into the cell I leave
            occ_next[v] = partner
        return True
    occ_next[v] = i
    q_to[i] = v
    return False


@njit(cache=True)
def configure(q_from, order, fixed_agents, fixed_vertices, nbrs, dist, seed, q_to, occ_now,
              occ_next, cand, degree, goals, swap, rotations, prefs, swap_agents):
    """Next configuration from q_from: agents in `fixed_agents` go to `fixed_vertices`, the rest
    follow PIBT in `order`. Writes q_to; returns False if no valid configuration results.

    `prefs` (n, 5) int32: each agent's candidate vertices in order of preference (-1 after the
    last), e.g. a learned policy's; (0, 5): PIBT's own order (distance to goal). `swap_agents`
    (n,) bool: the agents the swap operation applies to; (0,): all (with `swap`).

    occ_now and occ_next must be all -1 on entry and are left so.
    """
    n = q_from.shape[0]
    for i in range(n):
        q_to[i] = -1
        occ_now[q_from[i]] = i
    ok = True
    for c in range(fixed_agents.shape[0]):
        i = fixed_agents[c]
        u = fixed_vertices[c]
        if occ_next[u] != -1:
            ok = False  # two constraints put agents in one cell
            break
        j = occ_now[u]
        if j != -1 and j != i and q_to[j] == q_from[i]:
            ok = False  # two constraints swap two agents
            break
        q_to[i] = u
        occ_next[u] = i
    if ok:
        for k in range(n):
            i = order[k]
            if q_to[i] == -1 and not _plan_agent(i, q_from, q_to, occ_now, occ_next, nbrs, dist,
                                                 seed, cand, degree, goals, swap, rotations,
                                                 prefs, swap_agents):
                ok = False  # i was left where a constrained agent goes
                break
    if ok and not rotations:
        # Constrained agents may still close a rotation among themselves.
        for a in range(n):
            if q_to[a] != q_from[a]:
                b = occ_now[q_to[a]]
                if b != -1 and b != a and _closes_cycle(a, b, q_from, q_to, occ_now):
                    ok = False
                    break
    for i in range(n):
        occ_now[q_from[i]] = -1
        if q_to[i] >= 0:
            occ_next[q_to[i]] = -1
    return ok
