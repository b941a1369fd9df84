"""What selecting the touching entries of a 25,000-entry contact set costs on XLA:CPU
(docs/PERFORMANCE.md, T9): ``jnp.nonzero(size=)`` against a bit-packed selection, each scanned
20 times in one jit, best of 7 calls, µs per selection.

    python docs/bench/stop18/selection_cost.py
"""

import time

import jax
import jax.numpy as jnp
import numpy as np

from jdem.neighbors import WORD, _select_in_word, pack_rows

N = 25_000
SIZE = N // 8
PASSES = 20


def by_nonzero(mask):
    return jnp.nonzero(mask, size=SIZE, fill_value=N)[0]


def by_packed_words(mask):
    words = pack_rows(mask[None])[0]
    counts = jax.lax.population_count(words).astype(jnp.int32)
    inclusive = jnp.cumsum(counts)
    k = jnp.arange(SIZE, dtype=jnp.int32)
    w = jnp.minimum(jnp.searchsorted(inclusive, k, side="right"), words.shape[0] - 1)
    bit = _select_in_word(words[w], k - (inclusive[w] - counts[w]))
    return jnp.where(k < inclusive[-1], w * WORD + bit, N).astype(jnp.int32)


def best_us(select, x):
    def body(c, _):
        return c + 1e-30 * select(c < 0.01).sum().astype(c.dtype), None

    run = jax.jit(lambda x: jax.lax.scan(body, x, None, length=PASSES)[0]).lower(x).compile()
    jax.block_until_ready(run(x))
    best = float("inf")
    for _ in range(7):
        t0 = time.perf_counter()
        jax.block_until_ready(run(x))
        best = min(best, time.perf_counter() - t0)
    return best / PASSES * 1e6


x = jnp.asarray(np.random.default_rng(0).random(N), jnp.float32)
same = jnp.array_equal(jax.jit(by_nonzero)(x < 0.01), jax.jit(by_packed_words)(x < 0.01))
print(f"{N} entries, 1 % touching, {SIZE} selected; the two agree: {bool(same)}")
for select in (by_nonzero, by_packed_words):
    print(f"  {select.__name__:16s} {best_us(select, x):6.0f} us")
