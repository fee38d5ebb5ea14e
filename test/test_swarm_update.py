"""
Step-by-step tests of ipso_tuner.swarm against an update computed by hand.

The expected state is computed in this file from the paper's eq. 13-24 as restated in
docs/ipso.md (normalized coordinates, 1-based ``t``, draw order, Vmax = vmax_fraction x range,
``s(t) = max(K - (t/N)^p, vmax_scale_min)``, velocity zeroed at a bound, strict improvement,
infeasible evaluations), one particle and one dimension at a time in scalar arithmetic,
without calling any helper of the module. The random numbers are replayed from the same seed
through numpy's Generator in the documented order: initial positions ``random((L, d))``,
initial velocities ``random((L, d))``, then per update ``r1 = random((L, d))``,
``r2 = random((L, d))``. Every comparison is exact (``assert_array_equal``): every operation of
the hand computation is one IEEE-754 operation on the same operands in the same order as the
formula is written in the doc, so no rounding difference is possible.

The solver's normalized state (positions, velocities, personal and global bests) is read from
``swarm_state.solver_to_json``, the public, documented full state; a crafted state is
loaded with ``solver_from_json``. No private attribute is used.
"""

import math

import numpy as np

from ipso_tuner.swarm import SwarmOptimizer
from ipso_tuner.swarm_state import solver_from_json, solver_to_json

# Table 1 bounds of one axis: Kpp [1/s], Kvp [V s/mm], Kvi; the ranges differ by 4 decades.
BOX = np.array([[50.0, 500.0], [0.02, 0.06], [0.0, 1.0]])
N = 10  # generations: with K = 0.8, p = 1.2, K - (t/N)^p < 0.05 from t = 8 on
L_RUN = 4
SEED = 20160806
INF = math.inf
NAN = math.nan

# Table 1 constants and the doc's defaults, written out here rather than read from the module.
W_MAX, W_MIN = 0.9, 0.4
C1J, C1F, C2J, C2F = 2.5, 0.5, 0.5, 2.5
PSO_C1 = PSO_C2 = 2.0
K, P, SCALE_MIN = 0.8, 1.2, 0.05
VMAX_FRACTION = 0.2


def coefficients(variant, t, n=N):
    """Return w(t), c1(t), c2(t), s(t) of docs/ipso.md's table (eq. 20-21), t 1-based."""
    # The ratio t/N is formed first, as the doc groups it (w_max - (w_max - w_min) t/N):
    # ((w_max - w_min) t) / N would be the same number up to the last bit.
    ratio = t / n
    w = W_MAX - (W_MAX - W_MIN) * ratio
    if variant == 'pso':
        return w, PSO_C1, PSO_C2, 1.0
    c1 = (C1F - C1J) * ratio + C1J
    c2 = (C2F - C2J) * ratio + C2J
    return w, c1, c2, max(K - ratio ** P, SCALE_MIN)


class HandSwarm:
    """The optimizer of docs/ipso.md, per particle and dimension, in normalized units."""

    def __init__(self, variant, rng, u, v, pbest_u, pbest_f, gbest_u, gbest_f, t_done):
        self.variant = variant
        self.rng = rng
        self.u = [list(map(float, row)) for row in u]
        self.v = [list(map(float, row)) for row in v]
        self.pbest_u = [list(map(float, row)) for row in pbest_u]
        self.pbest_f = list(map(float, pbest_f))
        self.gbest_u = list(map(float, gbest_u))
        self.gbest_f = float(gbest_f)
        self.t_done = t_done

    @classmethod
    def from_seed(cls, variant, seed, particles, dim):
        """Generation 1 of eq. 13: u = rand(), V = (2 rand() - 1) Vmax, Vmax = 0.2 x range 1."""
        rng = np.random.default_rng(seed)
        first = rng.random((particles, dim))
        second = rng.random((particles, dim))
        vmax = VMAX_FRACTION * 1.0  # the normalized range is 1
        v = [[(2.0 * second[i, j] - 1.0) * vmax for j in range(dim)] for i in range(particles)]
        return cls(variant, rng, first, v, first, [INF] * particles, [NAN] * dim, INF, 0)

    def candidates(self):
        """Real units: lo + u (hi - lo), clipped to [lo, hi] (docs/ipso.md, Coordinates)."""
        out = np.empty((len(self.u), len(BOX)))
        for i, row in enumerate(self.u):
            for j, u in enumerate(row):
                lo, hi = BOX[j]
                out[i, j] = min(max(lo + u * (hi - lo), lo), hi)
        return out

    def tell(self, fitness, feasible=None):
        """Bests (eq. 15-18, strictly smaller, infeasible never), then the move unless t = N."""
        t = self.t_done + 1
        particles = len(self.u)
        ok = [math.isfinite(f) and (feasible is None or bool(feasible[i]))
              for i, f in enumerate(fitness)]
        for i in range(particles):
            if ok[i] and fitness[i] < self.pbest_f[i]:
                self.pbest_f[i] = fitness[i]
                self.pbest_u[i] = list(self.u[i])
        leader = None
        for i in range(particles):
            if ok[i] and (leader is None or fitness[i] < fitness[leader]):
                leader = i
        if leader is not None and fitness[leader] < self.gbest_f:
            self.gbest_f = fitness[leader]
            self.gbest_u = list(self.u[leader])
        self.t_done = t
        if t < N:
            self.move(t)
        return [f if good else NAN for f, good in zip(fitness, ok)]

    def move(self, t):
        """Eq. 19 (velocity), 21-22 (scaled limit), 23 (position), 24 (position clip)."""
        w, c1, c2, scale = coefficients(self.variant, t)
        limit = scale * VMAX_FRACTION
        shape = (len(self.u), len(self.u[0]))
        r1 = self.rng.random(shape)
        r2 = self.rng.random(shape)
        for i in range(shape[0]):
            for j in range(shape[1]):
                x = self.u[i][j]
                # No feasible personal best: no cognitive term; no feasible evaluation at all
                # in the run: no social term (docs/ipso.md, Infeasible evaluations).
                p = self.pbest_u[i][j] if self.pbest_f[i] < INF else x
                g = self.gbest_u[j] if self.gbest_f < INF else x
                vel = w * self.v[i][j] + c1 * r1[i, j] * (p - x) + c2 * r2[i, j] * (g - x)
                vel = min(max(vel, -limit), limit)
                new = x + vel
                if new > 1.0 or new < 0.0:
                    new = min(max(new, 0.0), 1.0)
                    vel = 0.0  # bound_velocity 'zero'
                self.u[i][j] = new
                self.v[i][j] = vel


def state_arrays(solver):
    """Return the solver's documented state (solver_to_json) as float arrays, None -> NaN."""
    state = solver_to_json(solver)

    def array(key):
        return np.array(state[key], dtype=float)

    return {'positions': array('positions'), 'velocities': array('velocities'),
            'pbest_u': array('personal_best_positions'),
            'pbest_f': array('personal_best_fitness'),
            'gbest_u': array('global_best_position'),
            'gbest_f': NAN if state['global_best_fitness'] is None
            else state['global_best_fitness'],
            'generation': state['generation'], 'rng_state': state['rng_state']}


def assert_same_state(solver, hand):
    """Compare every documented state field with the hand computation, bit for bit."""
    got = state_arrays(solver)
    np.testing.assert_array_equal(got['positions'], hand.u, err_msg='positions')
    np.testing.assert_array_equal(got['velocities'], hand.v, err_msg='velocities')
    np.testing.assert_array_equal(got['pbest_u'], hand.pbest_u, err_msg='personal bests')
    # solver_to_json writes a missing best (inf internally) as null.
    np.testing.assert_array_equal(got['pbest_f'], [f if f < INF else NAN for f in hand.pbest_f],
                                  err_msg='personal best fitness')
    np.testing.assert_array_equal(got['gbest_u'], hand.gbest_u, err_msg='global best')
    np.testing.assert_array_equal(got['gbest_f'], hand.gbest_f if hand.gbest_f < INF else NAN,
                                  err_msg='global best fitness')
    assert got['generation'] == hand.t_done
    assert got['rng_state'] == hand.rng.bit_generator.state


# A crafted swarm of six particles in normalized coordinates, loaded with solver_from_json, then
# one generation told. The global best g sits at (0.9, 0.1, 0.7) with fitness 2.0.
GBEST_U, GBEST_F = [0.9, 0.1, 0.7], 2.0
CRAFTED = [
    # u, v, personal best u, personal best fitness, fitness told now, feasible
    # 0: strictly better than its personal best (3.0 < 3.5), not the global; inertia 0.45 in
    #    dimension 0 beyond every velocity limit used here, with a social pull the same way.
    ([0.5, 0.6, 0.45], [0.45, 0.05, -0.02], [0.2, 0.2, 0.2], 3.5, 3.0, True),
    # 1: no feasible personal best yet, infeasible now (NaN); driven through the upper bound.
    ([0.995, 0.5, 0.5], [0.45, 0.0, 0.0], [0.995, 0.5, 0.5], INF, NAN, True),
    # 2: the lowest value told (1.0) but marked infeasible; driven through the lower bound.
    ([0.5, 0.004, 0.5], [0.0, -0.45, 0.0], [0.5, 0.004, 0.5], INF, 1.0, False),
    # 3: -inf is infeasible: its personal best (4.0) stays.
    ([0.62, 0.52, 0.41], [0.01, -0.01, 0.0], [0.6, 0.5, 0.4], 4.0, -INF, True),
    # 4: ties the global best (2.0) at another position: the global best stays; its personal
    #    best (2.5) is replaced. In dimension 2 it sits on g, with inertia -0.3.
    ([0.8, 0.3, 0.7], [0.02, -0.01, -0.3], [0.1, 0.1, 0.1], 2.5, 2.0, True),
    # 5: ties its own personal best (3.0) at another position: not replaced. Close to its
    #    personal best and to g, small velocity: for any r1, r2, no clip and no bound at t = 3
    #    (IPSO) and t = 8 (PSO), so w(t), c1(t) and c2(t) all show in its new velocity.
    ([0.88, 0.1, 0.69], [0.005, 0.0, -0.005], [0.86, 0.12, 0.68], 3.0, 3.0, True),
]


def crafted(variant, t):
    """Return (solver, hand) holding the crafted swarm before generation ``t`` is told."""
    particles = len(CRAFTED)
    solver = SwarmOptimizer(BOX, variant=variant, generations=N, particles=particles,
                            rng=np.random.default_rng(SEED))
    state = solver_to_json(solver)
    state.update(generation=t - 1,
                 positions=[row[0] for row in CRAFTED],
                 velocities=[row[1] for row in CRAFTED],
                 personal_best_positions=[row[2] for row in CRAFTED],
                 personal_best_fitness=[row[3] if row[3] < INF else None for row in CRAFTED],
                 global_best_position=GBEST_U, global_best_fitness=GBEST_F)
    solver = solver_from_json(state)
    rng = np.random.default_rng(SEED)
    rng.random((particles, len(BOX)))  # the initial positions ...
    rng.random((particles, len(BOX)))  # ... and velocities the constructor drew
    hand = HandSwarm(variant, rng, [r[0] for r in CRAFTED], [r[1] for r in CRAFTED],
                     [r[2] for r in CRAFTED], [r[3] for r in CRAFTED], GBEST_U, GBEST_F, t - 1)
    return solver, hand


def tell_crafted(variant, t):
    """Tell generation ``t`` of the crafted swarm to both; return (solver, hand, record)."""
    solver, hand = crafted(variant, t)
    np.testing.assert_array_equal(solver.ask(), hand.candidates())
    fitness = [row[4] for row in CRAFTED]
    feasible = [row[5] for row in CRAFTED]
    record = solver.tell(fitness, feasible)
    told = hand.tell(fitness, feasible)
    np.testing.assert_array_equal(record.fitness, told)
    w, c1, c2, scale = coefficients(variant, t)
    assert (record.generation, record.w, record.c1, record.c2, record.vmax_scale) == \
        (t, w, c1, c2, scale)
    assert_same_state(solver, hand)
    np.testing.assert_array_equal(solver.ask(), hand.candidates())
    return solver, hand, record


def assert_crafted_bests(solver, record):
    """Check the bests of the crafted generation, which do not depend on the variant or t."""
    got = state_arrays(solver)
    np.testing.assert_array_equal(got['pbest_f'], [3.0, NAN, NAN, 4.0, 2.0, 3.0])
    np.testing.assert_array_equal(got['pbest_u'][0], CRAFTED[0][0])  # strictly better
    np.testing.assert_array_equal(got['pbest_u'][3], CRAFTED[3][2])  # -inf is infeasible
    np.testing.assert_array_equal(got['pbest_u'][4], CRAFTED[4][0])  # strictly better
    np.testing.assert_array_equal(got['pbest_u'][5], CRAFTED[5][2])  # a tie: kept
    # Neither the infeasible 1.0 and -inf nor the tie at 2.0 replaces the global best.
    np.testing.assert_array_equal(got['gbest_u'], GBEST_U)
    assert got['gbest_f'] == GBEST_F == record.best_fitness
    np.testing.assert_array_equal(record.best_x, BOX[:, 0] + np.array(GBEST_U) * np.ptp(BOX, 1))
    np.testing.assert_array_equal(record.fitness, [3.0, NAN, NAN, NAN, 2.0, 3.0])


def test_the_first_generation_is_drawn_in_the_documented_order():
    solver = SwarmOptimizer(BOX, generations=N, particles=L_RUN, rng=np.random.default_rng(SEED))
    hand = HandSwarm.from_seed('ipso', SEED, L_RUN, len(BOX))
    assert_same_state(solver, hand)
    np.testing.assert_array_equal(solver.ask(), hand.candidates())


def test_one_ipso_update_by_hand():
    t = 3
    solver, hand, record = tell_crafted('ipso', t)
    assert_crafted_bests(solver, record)
    got = state_arrays(solver)
    limit = (K - (t / N) ** P) * VMAX_FRACTION  # eq. 21-22, 0.113 here, above the floor
    # Particle 0, dimension 0: inertia alone (0.75 x 0.45) exceeds the limit: clipped to +V_t.
    assert got['velocities'][0, 0] == limit
    assert got['positions'][0, 0] == 0.5 + limit
    # Particle 1 left through the upper bound, particle 2 through the lower: position on the
    # wall (eq. 24), that velocity component zeroed.
    assert (got['positions'][1, 0], got['velocities'][1, 0]) == (1.0, 0.0)
    assert (got['positions'][2, 1], got['velocities'][2, 1]) == (0.0, 0.0)
    # Particle 4, dimension 2, sits on g: inertia only, 0.75 x -0.3, beyond the limit.
    assert got['velocities'][4, 2] == -limit
    # Particle 5 is inside the box and below the limit: its velocity is eq. 19 unclipped.
    assert np.all(np.abs(got['velocities'][5]) < limit) and np.all(got['velocities'][5] != 0.0)


def test_ipso_velocity_limit_is_floored_where_k_minus_t_over_n_to_the_p_is_too_small():
    t = 8
    # K - (t/N)^p = 0.8 - 0.8^1.2 = 0.035 < vmax_scale_min = 0.05: the limit is 0.05 Vmax.
    solver, hand, record = tell_crafted('ipso', t)
    assert_crafted_bests(solver, record)
    got = state_arrays(solver)
    assert record.vmax_scale == SCALE_MIN
    floor = SCALE_MIN * VMAX_FRACTION
    assert got['velocities'][0, 0] == floor and got['velocities'][4, 2] == -floor
    assert (got['positions'][1, 0], got['velocities'][1, 0]) == (1.0, 0.0)
    assert (got['positions'][2, 1], got['velocities'][2, 1]) == (0.0, 0.0)


def test_one_pso_update_by_hand():
    t = 8
    solver, hand, record = tell_crafted('pso', t)
    assert_crafted_bests(solver, record)
    got = state_arrays(solver)
    # Standard PSO: c1 = c2 = 2, the limit is Vmax itself (s = 1) whatever t.
    assert (record.c1, record.c2, record.vmax_scale) == (2.0, 2.0, 1.0)
    assert got['velocities'][0, 0] == VMAX_FRACTION  # 0.5 x 0.45 + a social pull > Vmax
    # Inertia alone, w(8) = 0.5: 0.5 x -0.3 = -0.15, inside Vmax (IPSO would clip it).
    assert got['velocities'][4, 2] == -0.15 and got['positions'][4, 2] == 0.7 - 0.15
    assert (got['positions'][1, 0], got['velocities'][1, 0]) == (1.0, 0.0)
    assert (got['positions'][2, 1], got['velocities'][2, 1]) == (0.0, 0.0)


# Fitness told in each generation of the full run (L = 4), with feasibility masks.
SCRIPT = [
    # 1: particles 1 and 3 tie at the new global best 3.0: the lower index (1) wins.
    ([5.0, 3.0, NAN, 3.0], None),
    # 2: particle 0 ties its personal best; 1 improves (the global best); 2 masked infeasible.
    ([5.0, 2.5, 1.0, 4.0], [True, True, False, True]),
    # 3: -inf is infeasible; particle 1 ties its own and the global best, 3 ties the global
    #    best while improving its own; 2's first feasible evaluation.
    ([-INF, 2.5, 6.0, 2.5], None),
    # 4: every evaluation infeasible: no best changes, the swarm still moves.
    ([NAN, INF, NAN, NAN], None),
    ([4.0, 2.0, 2.0, INF], None),
    ([1.5, 2.2, 1.9, 0.9], None),
    ([1.4, 2.0, 1.9, 0.9], [True, True, True, False]),
    ([NAN, 1.0, 3.0, 0.95], None),
    ([0.8, 1.0, 0.8, 2.0], None),
    ([0.5, NAN, 0.4, 0.4], None),
]


def check_run(variant):
    """Run N generations of SCRIPT on the solver and by hand, comparing after every tell."""
    solver = SwarmOptimizer(BOX, variant=variant, generations=N, particles=L_RUN,
                            rng=np.random.default_rng(SEED))
    hand = HandSwarm.from_seed(variant, SEED, L_RUN, len(BOX))
    candidates = []
    for t, (fitness, feasible) in enumerate(SCRIPT, start=1):
        asked = solver.ask()
        np.testing.assert_array_equal(asked, hand.candidates(), err_msg=f'candidates, t={t}')
        candidates.append(asked)
        record = solver.tell(fitness, feasible)
        np.testing.assert_array_equal(record.fitness, hand.tell(fitness, feasible))
        assert (record.generation, record.w, record.c1, record.c2, record.vmax_scale) == \
            (t, *coefficients(variant, t))
        assert_same_state(solver, hand)
    return solver, candidates


def test_a_whole_ipso_run_matches_the_hand_computation_step_by_step():
    solver, candidates = check_run('ipso')
    history = solver.history
    # Generation 1: the tie at 3.0 goes to particle 1; generation 3's ties replace nothing.
    np.testing.assert_array_equal(history[0].best_x, candidates[0][1])
    np.testing.assert_array_equal(history[2].best_x, candidates[1][1])
    assert [r.best_fitness for r in history[:5]] == [3.0, 2.5, 2.5, 2.5, 2.0]
    result = solver.result()
    assert (result.fun, result.nit, result.nfev, result.success) == (0.4, N, N * L_RUN, True)
    np.testing.assert_array_equal(result.x, candidates[-1][2])


def test_a_whole_pso_run_matches_the_hand_computation_step_by_step():
    solver, candidates = check_run('pso')
    np.testing.assert_array_equal(solver.history[0].best_x, candidates[0][1])
    np.testing.assert_array_equal(solver.result().x, candidates[-1][2])
