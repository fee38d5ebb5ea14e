"""
IPSO and standard PSO (Huang et al., Procedia CIRP 41 (2016) 806-811, Section 3) as ask/tell.

Pure numpy, no ROS. :class:`SwarmOptimizer` is driven one generation at a time (``ask`` the
candidate gains, evaluate them anywhere, ``tell`` their fitness), so the tuner node can run it
from callbacks and the offline twin from a loop; :func:`minimize` is the loop for a Python
objective. The full rationale is in ``docs/ipso.md``; the decisions in short:

Algorithm (paper eq. 13-24)
    Generation 1 is drawn uniformly in the box (eq. 13). After generation ``t`` is evaluated,
    personal bests (eq. 15-16) and the global best (eq. 17-18) are updated synchronously, and,
    unless ``t == N``, the swarm moves (eq. 19-24) with the coefficients at that ``t``::

        V(t+1) = w(t) V(t) + c1(t) r1 (P_i - X(t)) + c2(t) r2 (P_g - X(t))      eq. 19
        V(t+1) clipped to [-V_t, V_t],  V_t = s(t) * Vmax                          eq. 21-22
        X(t+1) = X(t) + V(t+1), clipped to the box                                 eq. 23-24

    with ``w(t) = w_max - (w_max - w_min) t / N`` for both variants; IPSO uses
    ``c1(t) = (c1f - c1j) t / N + c1j``, ``c2(t) = (c2f - c2j) t / N + c2j`` (eq. 20) and
    ``s(t) = max(K - (t/N)^p, vmax_scale_min)``; standard PSO uses constant ``c1 = c2 = 2.0``
    (Shi & Eberhart 1998, the paper's ref. [15]; the paper does not state its PSO constants)
    and ``s = 1``.
Time index
    ``t`` is the 1-based generation number, as in the paper (``X_ij(1)`` is the initial swarm,
    eq. 13; eq. 5/19 give ``V(t+1)`` from the coefficients at ``t``). The updates therefore use
    ``t = 1 .. N-1``; ``w_min``, ``c1f``, ``c2f`` are the formula's values at ``t = N``, which
    no update uses.
Stopping rule (a deviation)
    The paper's step 6, "If g>N ... finished", with step 11's ``t=t+1``, read literally evaluates
    generations ``1 .. N+1``. The run stops after generation ``N`` instead (``N * L``
    evaluations), as the paper's results count: Fig. 3 shows 50 generations for ``N = 50`` and
    6 x 50 = 300 circle evaluations match the reported 40-minute tuning.
Negative velocity scale
    ``K - (t/N)^p`` is negative for ``t/N > K^(1/p)`` (0.83 with the paper's values), which
    would make the clip interval of eq. 22 empty. It is floored at ``vmax_scale_min`` (default
    0.05): the last generations keep a small, positive search radius.
Vmax
    Per dimension, ``vmax_fraction`` (default 0.2) of that dimension's range; the initial
    velocities are uniform in ``[-Vmax, Vmax]`` (the paper: "initial velocity ... randomly
    generated" within ``[Vjmin, Vjmax]``).
Coordinates
    The swarm lives in normalized coordinates ``u = (x - lo) / (hi - lo)`` in ``[0, 1]^d``.
    Every operation is per dimension, so this is the same algorithm as in real units with a
    per-dimension Vmax, but well conditioned (the gains' ranges differ by four orders of
    magnitude). ``ask`` maps back and clips, so a candidate never leaves ``[lo, hi]`` even by
    rounding.
Velocity at a bound
    The paper clips the position (eq. 24) and is silent about the velocity. Default
    ``bound_velocity='zero'``: a velocity component that carried the particle out of the box is
    set to zero. With ``'keep'`` it is kept, and the inertia then pushes the particle against
    the wall for several more generations, re-evaluating the same boundary point; on a real
    machine every evaluation costs a circle period, so ``'zero'`` is the default.
Bests
    A particle replaces its personal best when its fitness is strictly better (smaller); the
    same for the global best, with the lowest particle index winning a tie inside a generation
    (the extracted eq. 15-18 read with the inequality inverted; the text says "better than").
Infeasible evaluations
    NaN, +-inf, or ``feasible=False`` in :meth:`SwarmOptimizer.tell`. They never become a
    personal or global best. A particle with no feasible personal best yet has no cognitive
    term (``P_i := X_i``); before any feasible evaluation there is no social term
    (``P_g := X_i``). A generation with every evaluation infeasible changes no best, and the
    swarm moves by inertia alone.
Random numbers and reproducibility
    The solver draws only from the ``numpy.random.Generator`` given to it, in this order:
    initial positions ``random((L, d))``, initial velocities ``random((L, d))``, then for each
    update ``r1 = random((L, d))`` and ``r2 = random((L, d))`` (row = particle, column =
    dimension). The number of draws never depends on fitness values, so two runs with the same
    seed (``numpy.random.default_rng(seed)``) and the same fitness values take the same
    decisions bit for bit, online or offline; the generator must not be shared with anything
    else.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from xy_tune_common.param_spec import from_mapping, spec, validate_fields

VARIANTS = ('ipso', 'pso')
BOUND_VELOCITY_MODES = ('zero', 'keep')

_field = dataclasses.field


@dataclasses.dataclass(frozen=True)
class SwarmOptions:
    """Constants of the optimizer; defaults are the paper's Table 1 where it gives them."""

    w_max: float = _field(default=0.9, metadata=spec(
        'Inertia weight at the start, w(0) (Table 1)', '-', 0.0, 2.0))
    w_min: float = _field(default=0.4, metadata=spec(
        'Inertia weight at the end, w(N) (Table 1)', '-', 0.0, 2.0))
    c1_initial: float = _field(default=2.5, metadata=spec(
        'IPSO cognitive coefficient at the start, c1j (Table 1)', '-', 0.0, 4.0))
    c1_final: float = _field(default=0.5, metadata=spec(
        'IPSO cognitive coefficient at the end, c1f (Table 1)', '-', 0.0, 4.0))
    c2_initial: float = _field(default=0.5, metadata=spec(
        'IPSO social coefficient at the start, c2j (Table 1)', '-', 0.0, 4.0))
    c2_final: float = _field(default=2.5, metadata=spec(
        'IPSO social coefficient at the end, c2f (Table 1)', '-', 0.0, 4.0))
    pso_c1: float = _field(default=2.0, metadata=spec(
        'Standard-PSO constant cognitive coefficient (Shi and Eberhart 1998)', '-', 0.0, 4.0))
    pso_c2: float = _field(default=2.0, metadata=spec(
        'Standard-PSO constant social coefficient (Shi and Eberhart 1998)', '-', 0.0, 4.0))
    vmax_k: float = _field(default=0.8, metadata=spec(
        'IPSO velocity-limit constant K in (K - (t/N)^p) Vmax (Table 1)', '-', 0.0, 2.0))
    vmax_p: float = _field(default=1.2, metadata=spec(
        'IPSO velocity-limit exponent p in (K - (t/N)^p) Vmax (Table 1)', '-', 0.01, 10.0))
    vmax_scale_min: float = _field(default=0.05, metadata=spec(
        'IPSO floor of the velocity-limit scale K - (t/N)^p, which turns negative late',
        '-', 1e-6, 1.0))
    vmax_fraction: float = _field(default=0.2, metadata=spec(
        'Maximum velocity Vmax per dimension as a fraction of that dimension\'s search range',
        '-', 1e-6, 1.0))
    bound_velocity: str = _field(default='zero', metadata=spec(
        'What a velocity component that left the box does: zero = set to 0, keep = unchanged',
        '', choices=BOUND_VELOCITY_MODES))

    def __post_init__(self) -> None:
        """Refuse a field outside its spec, or an inertia weight that would increase."""
        validate_fields(self)
        # The paper's w decreases linearly from w_max to w_min; w_min > w_max would silently
        # turn that into an increasing inertia, which no part of the paper describes.
        if self.w_min > self.w_max:
            raise ValueError(f'w_min = {self.w_min} must not exceed w_max = {self.w_max}')


@dataclasses.dataclass(frozen=True)
class Schedule:
    """
    Coefficients of the velocity update at one time index ``t``.

    Attributes
    ----------
    w, c1, c2 : float
        Inertia weight and acceleration coefficients [-].
    vmax_scale : float
        Velocity limit as a fraction of Vmax [-] (1 for standard PSO).

    """

    w: float
    c1: float
    c2: float
    vmax_scale: float


def schedule(t: int, generations: int, variant: str, options: SwarmOptions) -> Schedule:
    """
    Return the coefficients of the velocity update that follows generation ``t``.

    Parameters
    ----------
    t : int
        1-based generation number (the paper's current iteration ``t``).
    generations : int
        Maximum number of generations ``N`` (the paper's ``N`` = ``Tmax``).
    variant : {'ipso', 'pso'}
        Optimizer variant.
    options : SwarmOptions
        Constants.

    Returns
    -------
    Schedule

    """
    _check_variant(variant)
    fraction = t / generations
    w = options.w_max - (options.w_max - options.w_min) * fraction
    if variant == 'pso':
        return Schedule(w, options.pso_c1, options.pso_c2, 1.0)
    c1 = (options.c1_final - options.c1_initial) * fraction + options.c1_initial
    c2 = (options.c2_final - options.c2_initial) * fraction + options.c2_initial
    scale = max(options.vmax_k - fraction ** options.vmax_p, options.vmax_scale_min)
    return Schedule(w, c1, c2, scale)


def _check_generator(rng: Any) -> np.random.Generator:
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f'rng must be a numpy.random.Generator (e.g. '
                        f'numpy.random.default_rng(seed)), not {type(rng).__name__}')
    return rng


@dataclasses.dataclass(frozen=True)
class GenerationRecord:
    """
    What happened in one generation.

    Attributes
    ----------
    generation : int
        1-based generation number ``t``.
    w, c1, c2, vmax_scale : float
        The schedule at this ``t`` (:func:`schedule`): the coefficients of the update that moves
        the swarm from this generation to the next (none follows the last generation).
    positions : ndarray, shape (L, d)
        Candidates of this generation, real units.
    fitness : ndarray, shape (L,)
        Their fitness; NaN where infeasible.
    best_fitness : float
        Global best fitness after this generation; NaN while none was feasible.
    best_x : ndarray, shape (d,)
        Global best position after this generation, real units; NaN while none was feasible.

    """

    generation: int
    w: float
    c1: float
    c2: float
    vmax_scale: float
    positions: NDArray[np.float64]
    fitness: NDArray[np.float64]
    best_fitness: float
    best_x: NDArray[np.float64]


@dataclasses.dataclass(frozen=True)
class SwarmState:
    """
    Everything a :class:`SwarmOptimizer` is, as plain data.

    :mod:`ipso_tuner.swarm_state` stores it as JSON.

    Attributes
    ----------
    variant : str
        ``'ipso'`` or ``'pso'``.
    generations, particles : int
        ``N`` and ``L``.
    bounds : ndarray, shape (d, 2)
        Search box, real units.
    options : SwarmOptions
        Constants.
    completed : int
        Generations told so far.
    positions, velocities, personal_best_positions : ndarray, shape (L, d)
        The swarm in the unit box.
    personal_best_fitness : ndarray, shape (L,)
        Inf where a particle has no feasible evaluation yet.
    global_best_position : ndarray, shape (d,)
        Unit box; NaN while none was feasible.
    global_best_fitness : float
        Inf while none was feasible.
    history : list of GenerationRecord
        One record per generation told.
    rng_state : dict
        ``bit_generator.state`` of the solver's generator.

    """

    variant: str
    generations: int
    particles: int
    bounds: NDArray[np.float64]
    options: SwarmOptions
    completed: int
    positions: NDArray[np.float64]
    velocities: NDArray[np.float64]
    personal_best_positions: NDArray[np.float64]
    personal_best_fitness: NDArray[np.float64]
    global_best_position: NDArray[np.float64]
    global_best_fitness: float
    history: list[GenerationRecord]
    rng_state: dict[str, Any]


@dataclasses.dataclass(frozen=True)
class SwarmResult:
    """
    Outcome of an optimization.

    Attributes
    ----------
    x : ndarray, shape (d,)
        Best position found, real units; NaN if no evaluation was feasible.
    fun : float
        Its fitness; NaN if no evaluation was feasible.
    nfev : int
        Evaluations performed.
    nit : int
        Generations completed.
    success : bool
        True when a feasible best exists.
    message : str
        How the run ended.
    history : list of GenerationRecord
        One record per completed generation.

    """

    x: NDArray[np.float64]
    fun: float
    nfev: int
    nit: int
    success: bool
    message: str
    history: list[GenerationRecord]


def _check_variant(variant: str) -> None:
    if variant not in VARIANTS:
        raise ValueError(f'variant must be one of {", ".join(VARIANTS)}, not {variant!r}')


def check_bounds(bounds: ArrayLike) -> NDArray[np.float64]:
    """
    Validate a search box.

    Parameters
    ----------
    bounds : array_like, shape (d, 2)
        ``[low, high]`` per dimension, real units.

    Returns
    -------
    ndarray, shape (d, 2)

    Raises
    ------
    ValueError
        If the shape is wrong, a bound is not finite, or ``low >= high``.

    """
    box = np.array(bounds, dtype=float)
    if box.ndim != 2 or box.shape[1] != 2 or box.shape[0] < 1:
        raise ValueError(f'bounds must have shape (d, 2), got {box.shape}')
    if not np.all(np.isfinite(box)):
        raise ValueError('bounds must be finite')
    bad = np.flatnonzero(box[:, 0] >= box[:, 1])
    if bad.size:
        raise ValueError(f'bounds of dimension {int(bad[0])} have low >= high: '
                         f'{box[bad[0]].tolist()}')
    return box


class SwarmOptimizer:
    """
    IPSO / standard PSO as an ask/tell solver (see the module docstring for every rule).

    Parameters
    ----------
    bounds : array_like, shape (d, 2)
        Search box ``[low, high]`` per dimension, real units.
    variant : {'ipso', 'pso'}
        Improved PSO of the paper, or standard PSO with linearly decreasing inertia.
    generations : int
        Number of generations ``N`` (every generation is evaluated, ``N * L`` evaluations).
    particles : int
        Swarm size ``L``.
    rng : numpy.random.Generator
        The solver's own generator; it draws the initial swarm at construction.
    options : SwarmOptions, optional
        Constants; default Table 1.

    Raises
    ------
    TypeError
        If ``rng`` is not a ``numpy.random.Generator`` (a seed or the legacy ``numpy.random``
        module is refused: only :func:`minimize` turns a seed into a generator).
    ValueError
        For a bad variant, box, ``generations`` or ``particles``.

    """

    def __init__(self, bounds: ArrayLike, *, variant: str = 'ipso', generations: int = 50,
                 particles: int = 6, rng: np.random.Generator,
                 options: SwarmOptions | None = None) -> None:
        self._configure(bounds, variant, generations, particles, rng, options)
        shape = (self._particles, self._bounds.shape[0])
        self._u = rng.random(shape)
        self._v = (2.0 * rng.random(shape) - 1.0) * self._options.vmax_fraction
        self._pbest_u = self._u.copy()
        self._pbest_f = np.full(self._particles, np.inf)
        self._gbest_u = np.full(shape[1], np.nan)
        self._gbest_f = np.inf
        self._completed = 0
        self._history: list[GenerationRecord] = []

    def _configure(self, bounds: ArrayLike, variant: str, generations: int, particles: int,
                   rng: np.random.Generator, options: SwarmOptions | None) -> None:
        _check_variant(variant)
        if generations < 1 or particles < 1:
            raise ValueError('generations and particles must be at least 1')
        self._bounds = check_bounds(bounds)
        self._variant = variant
        self._generations = int(generations)
        self._particles = int(particles)
        self._rng = _check_generator(rng)
        self._options = options if options is not None else SwarmOptions()

    @property
    def bounds(self) -> NDArray[np.float64]:
        """Search box, shape (d, 2), real units."""
        return self._bounds.copy()

    @property
    def variant(self) -> str:
        """``'ipso'`` or ``'pso'``."""
        return self._variant

    @property
    def generations(self) -> int:
        """Number of generations ``N``."""
        return self._generations

    @property
    def particles(self) -> int:
        """Swarm size ``L``."""
        return self._particles

    @property
    def options(self) -> SwarmOptions:
        """The constants in use."""
        return self._options

    @property
    def generation(self) -> int:
        """Generations completed (told) so far; :meth:`ask` returns generation this + 1."""
        return self._completed

    @property
    def done(self) -> bool:
        """True when all ``N`` generations have been told."""
        return self._completed >= self._generations

    @property
    def history(self) -> list[GenerationRecord]:
        """Records of the completed generations."""
        return list(self._history)

    @property
    def best_fitness(self) -> float:
        """Global best fitness so far; NaN while no evaluation was feasible."""
        return float(self._gbest_f) if np.isfinite(self._gbest_f) else np.nan

    @property
    def best_x(self) -> NDArray[np.float64]:
        """Global best position so far, shape (d,), real units; NaN while none is feasible."""
        return self._to_real(self._gbest_u)

    def _to_real(self, u: NDArray[np.float64]) -> NDArray[np.float64]:
        low, high = self._bounds[:, 0], self._bounds[:, 1]
        return np.clip(low + u * (high - low), low, high)

    def ask(self) -> NDArray[np.float64]:
        """
        Return the candidates of the next generation.

        Returns
        -------
        ndarray, shape (L, d)
            One candidate per row, real units, inside the bounds. Calling ``ask`` again before
            ``tell`` returns the same candidates.

        Raises
        ------
        RuntimeError
            When all generations are done.

        """
        if self.done:
            raise RuntimeError('all generations are done')
        return self._to_real(self._u)

    def tell(self, fitness: ArrayLike, feasible: ArrayLike | None = None) -> GenerationRecord:
        """
        Report the fitness of the candidates of the last :meth:`ask` and move the swarm.

        Parameters
        ----------
        fitness : array_like, shape (L,)
            Fitness per candidate (smaller is better); NaN or infinite = infeasible.
        feasible : array_like of bool, shape (L,), optional
            False marks an evaluation infeasible whatever its fitness.

        Returns
        -------
        GenerationRecord
            The record of the generation just completed.

        """
        if self.done:
            raise RuntimeError('all generations are done')
        values = np.asarray(fitness, dtype=float)
        if values.shape != (self._particles,):
            raise ValueError(f'fitness must have shape ({self._particles},), got {values.shape}')
        ok = np.isfinite(values)
        if feasible is not None:
            ok &= np.asarray(feasible, dtype=bool).reshape(self._particles)
        effective = np.where(ok, values, np.inf)
        improved = effective < self._pbest_f
        self._pbest_f = np.where(improved, effective, self._pbest_f)
        self._pbest_u[improved] = self._u[improved]
        leader = int(np.argmin(effective))
        if effective[leader] < self._gbest_f:
            self._gbest_f = float(effective[leader])
            self._gbest_u = self._u[leader].copy()
        t = self._completed + 1
        coefficients = schedule(t, self._generations, self._variant, self._options)
        record = GenerationRecord(t, coefficients.w, coefficients.c1, coefficients.c2,
                                  coefficients.vmax_scale, self._to_real(self._u),
                                  np.where(ok, values, np.nan), self.best_fitness, self.best_x)
        self._history.append(record)
        self._completed = t
        if not self.done:
            self._move(coefficients)
        return record

    def _move(self, coefficients: Schedule) -> None:
        """Velocity and position update, eq. 19-24, in normalized coordinates."""
        shape = self._u.shape
        r1 = self._rng.random(shape)
        r2 = self._rng.random(shape)
        has_personal = np.isfinite(self._pbest_f)[:, None]
        personal = np.where(has_personal, self._pbest_u, self._u)
        social = self._gbest_u if np.isfinite(self._gbest_f) else self._u
        velocity = (coefficients.w * self._v + coefficients.c1 * r1 * (personal - self._u)
                    + coefficients.c2 * r2 * (social - self._u))
        limit = coefficients.vmax_scale * self._options.vmax_fraction
        velocity = np.clip(velocity, -limit, limit)
        moved = self._u + velocity
        outside = (moved < 0.0) | (moved > 1.0)
        self._u = np.clip(moved, 0.0, 1.0)
        if self._options.bound_velocity == 'zero':
            velocity = np.where(outside, 0.0, velocity)
        self._v = velocity

    def result(self, message: str | None = None) -> SwarmResult:
        """
        Summarize the run so far.

        Parameters
        ----------
        message : str, optional
            How the run ended; default says how many generations were completed.

        """
        feasible = bool(np.isfinite(self._gbest_f))
        if message is None:
            message = f'{self._completed} of {self._generations} generations completed'
            if not feasible:
                message += '; no evaluation was feasible'
        return SwarmResult(self.best_x, self.best_fitness, self._completed * self._particles,
                           self._completed, feasible, message, self.history)

    def state(self) -> SwarmState:
        """
        Return a copy of the complete state.

        Returns
        -------
        SwarmState
            :meth:`from_state` of it continues bit for bit as if never stopped.

        """
        return SwarmState(
            variant=self._variant, generations=self._generations, particles=self._particles,
            bounds=self._bounds.copy(), options=self._options, completed=self._completed,
            positions=self._u.copy(), velocities=self._v.copy(),
            personal_best_positions=self._pbest_u.copy(),
            personal_best_fitness=self._pbest_f.copy(),
            global_best_position=self._gbest_u.copy(), global_best_fitness=float(self._gbest_f),
            history=list(self._history), rng_state=self._rng.bit_generator.state)

    @classmethod
    def from_state(cls, state: SwarmState) -> SwarmOptimizer:
        """
        Rebuild a solver from :meth:`state`, with its own generator in ``state.rng_state``.

        Parameters
        ----------
        state : SwarmState
            The state to continue from.

        """
        # Seeded with 0 only to avoid drawing OS entropy: the state is overwritten at once.
        bit_generator = getattr(np.random, state.rng_state['bit_generator'])(0)
        bit_generator.state = state.rng_state
        solver = cls.__new__(cls)
        solver._configure(state.bounds, state.variant, state.generations, state.particles,
                          np.random.Generator(bit_generator), state.options)
        solver._completed = int(state.completed)
        solver._u = np.array(state.positions, dtype=float)
        solver._v = np.array(state.velocities, dtype=float)
        solver._pbest_u = np.array(state.personal_best_positions, dtype=float)
        solver._pbest_f = np.array(state.personal_best_fitness, dtype=float)
        solver._gbest_u = np.array(state.global_best_position, dtype=float)
        solver._gbest_f = float(state.global_best_fitness)
        solver._history = list(state.history)
        return solver


def minimize(fun: Callable[[NDArray[np.float64]], Any], bounds: ArrayLike, *,
             variant: str = 'ipso', generations: int = 50, particles: int = 6,
             rng: np.random.Generator | int | None = None, vectorized: bool = False,
             callback: Callable[[GenerationRecord], Any] | None = None,
             **options: Any) -> SwarmResult:
    """
    Minimize ``fun`` over a box with IPSO or standard PSO.

    Parameters
    ----------
    fun : callable
        ``fun(x)`` with ``x`` of shape (d,) returning a float, or, with ``vectorized=True``,
        ``fun(X)`` with ``X`` of shape (L, d) returning shape (L,). NaN/inf = infeasible.
    bounds : array_like, shape (d, 2)
        ``[low, high]`` per dimension, real units.
    variant : {'ipso', 'pso'}
        Optimizer variant.
    generations, particles : int
        ``N`` and ``L``; ``N * L`` evaluations.
    rng : numpy.random.Generator or int or None
        The generator, or a seed (an int, or None for fresh OS entropy) for
        ``numpy.random.default_rng``, like SciPy's ``rng`` argument.
    vectorized : bool
        Evaluate a whole generation in one call.
    callback : callable, optional
        Called with each :class:`GenerationRecord`; a true return value stops the run.
    **options
        Fields of :class:`SwarmOptions`, validated against their specs.

    Returns
    -------
    SwarmResult

    Raises
    ------
    TypeError
        If ``rng`` is none of these (e.g. the legacy ``numpy.random`` module, a bool).

    """
    if rng is None or (isinstance(rng, (int, np.integer)) and not isinstance(rng, bool)):
        generator = np.random.default_rng(rng)
    elif isinstance(rng, np.random.Generator):
        generator = rng
    else:
        raise TypeError(f'rng must be a numpy.random.Generator, an int seed or None, not '
                        f'{type(rng).__name__}')
    solver = SwarmOptimizer(bounds, variant=variant, generations=generations,
                            particles=particles, rng=generator,
                            options=from_mapping(SwarmOptions, options))
    while not solver.done:
        candidates = solver.ask()
        if vectorized:
            fitness = np.asarray(fun(candidates), dtype=float)
        else:
            fitness = np.array([fun(x) for x in candidates], dtype=float)
        record = solver.tell(fitness)
        if callback is not None and callback(record):
            return solver.result(f'stopped by the callback after generation '
                                 f'{record.generation}')
    return solver.result()
