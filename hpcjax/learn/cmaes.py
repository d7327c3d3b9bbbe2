"""CMA-ES as a tuner of the 12 prosthetic impedances (registered as "cmaes"): evosax's CMA_ES
(Hansen's defaults for 12 dimensions), started at the trial's initial impedance with a step
size of cfg.cmaes_sigma action bounds, minimising the walk cost (hpcjax.learn.tuner).

Sequential ask-and-tell: a generation's lambda = cfg.cmaes_population candidates are asked at
once and walked one per learning step; after the lambda-th walk the generation is told and the
next asked. The fitness told for a candidate is that of the walk it gave, even where the trial
changed the impedance walked (clipped to the impedance box, actuator noise, a safety reset of a
phase): evaluate the repaired point, tell the one asked, the usual boundary handling of CMA-ES.
The recommendation is the distribution's mean (the best walk so far is the luckiest of noisy
walks, not the best impedance).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from hpcjax.learn import tuner
from hpcjax.learn.config import LearnConfig

DIM = 12


JACOBI_SWEEPS = 10  # cyclic Jacobi sweeps: 12 x 12 covariances reach float64 rounding in 6-8
_PAIRS = np.array([(p, q) for p in range(DIM) for q in range(p + 1, DIM)], np.int32)  # NumPy: no leaked tracer


def jacobi_eigh(a, sweeps: int = JACOBI_SWEEPS):
    """(eigenvalues, eigenvectors as columns) of a symmetric matrix by cyclic Jacobi rotations
    (Golub & Van Loan, Alg. 8.5.2), in plain JAX ops. Why not jnp.linalg.eigh: on CPU it is a
    LAPACK call whose batched form splits the batch over the intra-op thread pool and waits on
    it; with two host devices each running its shard, both pool threads blocked there and the
    study hung (seen in gdb: jax::ParallelBatchMap -> BlockingCounter::Wait, at 80 trials per
    device). Rotations are also the same ops whatever the batch."""
    n = a.shape[-1]
    pairs = _PAIRS if n == DIM else np.array([(p, q) for p in range(n) for q in range(p + 1, n)], np.int32)

    def rotate(carry, pq):
        a, v = carry
        p, q = pq[0], pq[1]
        apq = a[p, q]
        tau = (a[q, q] - a[p, p]) / (2.0 * jnp.where(apq == 0, 1.0, apq))
        t = jnp.where(tau >= 0, 1.0, -1.0) / (jnp.abs(tau) + jnp.sqrt(1.0 + tau**2))
        t = jnp.where(apq == 0, 0.0, t)
        c = 1.0 / jnp.sqrt(1.0 + t**2)
        s = t * c
        ap, aq = a[p], a[q]  # rows: J^T A
        a = a.at[p].set(c * ap - s * aq).at[q].set(s * ap + c * aq)
        cp, cq = a[:, p], a[:, q]  # columns: (J^T A) J
        a = a.at[:, p].set(c * cp - s * cq).at[:, q].set(s * cp + c * cq)
        vp, vq = v[:, p], v[:, q]
        v = v.at[:, p].set(c * vp - s * vq).at[:, q].set(s * vp + c * vq)
        return (a, v), None

    def sweep(_, carry):
        return jax.lax.scan(rotate, carry, pairs)[0]

    a, v = jax.lax.fori_loop(0, sweeps, sweep, (a, jnp.eye(n, dtype=a.dtype)))
    return jnp.diagonal(a), v


def _eigen_decomposition(C):
    """evosax's CMA-ES eigen decomposition (symmetrised, clipped, diagonally loaded), its
    eigh by jacobi_eigh."""
    C = (C + C.T) / 2
    d = jnp.diag_indices_from(C)
    C = jnp.minimum(C.at[d].set(jnp.maximum(C[d], 0.0)), 1e8) + 1e-8 * jnp.eye(C.shape[0])
    D_sq, B = jacobi_eigh(C)
    return C, B, jnp.sqrt(jnp.maximum(D_sq, 1e-8))


def strategy(cfg: LearnConfig):
    """The evosax strategy and its parameters (lambda is static, the step size traced): evosax's
    CMA_ES with its sampling step's eigen decomposition by jacobi_eigh."""
    from evosax.algorithms import CMA_ES

    class JacobiCMAES(CMA_ES):
        def _ask(self, key, state, params):  # evosax 0.3's _ask, Eqs. (38)-(40), eigh replaced
            C, B, D = _eigen_decomposition(state.C)
            z = jax.random.normal(key, (self.population_size, self.num_dims))
            z = (z @ jnp.diag(D).T) @ B.T
            return state.mean + state.std * z, state.replace(C=C, B=B, D=D)

    es = JacobiCMAES(population_size=cfg.cmaes_population, solution=jnp.zeros(DIM))
    return es, es.default_params.replace(std_init=jnp.asarray(cfg.cmaes_sigma, jnp.float64))


@struct.dataclass
class CMAESState:
    es: object  # evosax's CMA-ES state (mean, step size, covariance, paths), in tuner coordinates
    population: jnp.ndarray  # (lambda, 12) this generation's candidates, tuner coordinates
    fitness: jnp.ndarray  # (lambda,) their walk costs as walked so far
    index: jnp.ndarray  # int32: the candidate walked next
    generation: jnp.ndarray  # int32: generations told
    walks: jnp.ndarray  # int32: walks seen (the start's included)
    pending: jnp.ndarray  # bool: the next walk is population[index] (False: the start)
    start: jnp.ndarray  # (12,) the trial's initial impedance, the coordinates' origin
    key: jnp.ndarray


def init(key, cfg: LearnConfig = LearnConfig(), impedance=None) -> CMAESState:
    if cfg.cmaes_population < 2:
        raise ValueError(f"learn.cmaes_population = {cfg.cmaes_population}: CMA-ES needs at least 2 candidates")
    es, params = strategy(cfg)
    k_init, k_ask, key = jax.random.split(key, 3)
    s = es.init(k_init, jnp.zeros(DIM), params)
    # finite, as the trial checks every leaf (evosax starts them at inf and nan)
    s = s.replace(best_fitness=jnp.asarray(tuner.FAIL_COST, s.best_fitness.dtype), best_solution=jnp.zeros(DIM))
    population, s = es.ask(k_ask, s, params)
    start = jnp.zeros(DIM) if impedance is None else jnp.asarray(impedance, jnp.float64)
    return CMAESState(es=s, population=population, fitness=jnp.full(cfg.cmaes_population, tuner.FAIL_COST),
                      index=jnp.zeros((), jnp.int32), generation=jnp.zeros((), jnp.int32),
                      walks=jnp.zeros((), jnp.int32), pending=jnp.zeros((), bool), start=start, key=key)


def act(state: CMAESState, cfg: LearnConfig):
    return tuner.to_impedance(cfg, state.start, state.population[state.index])


def recommend(state: CMAESState, cfg: LearnConfig):
    return tuner.to_impedance(cfg, state.start, state.es.mean)


def update(state: CMAESState, cfg: LearnConfig, walked, cost, valid=True) -> CMAESState:
    """Score the walk just made; after the generation's last candidate, tell and ask anew."""
    es, params = strategy(cfg)
    f = tuner.scalar(cost)
    valid = jnp.asarray(valid, bool)
    scored = valid & state.pending
    fitness = jnp.where(scored, state.fitness.at[state.index].set(f), state.fitness)
    index = state.index + scored.astype(jnp.int32)
    full = index >= cfg.cmaes_population
    k_tell, k_ask, key = jax.random.split(state.key, 3)
    told, _ = es.tell(k_tell, state.population, fitness, state.es, params)
    population, told = es.ask(k_ask, told, params)
    pick = lambda new, old: jax.tree.map(lambda a, b: jnp.where(full, a, b), new, old)
    return CMAESState(es=pick(told, state.es), population=pick(population, state.population),
                      fitness=jnp.where(full, tuner.FAIL_COST, fitness), index=jnp.where(full, 0, index),
                      generation=state.generation + full.astype(jnp.int32),
                      walks=state.walks + valid.astype(jnp.int32), pending=state.pending | valid,
                      start=state.start, key=jnp.where(full, key, state.key))
