"""Colored (1/f^beta) noise by the FFT method, in JAX.

Random Fourier coefficients with amplitude f^(-beta/2) (the lowest frequency bin is used
for f = 0, so the mean wanders but stays bounded) are transformed back with an inverse
real FFT and scaled to unit variance. beta = 0 is white noise, beta = 1 pink.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp


def colored_noise(key, beta: float, shape: tuple) -> jnp.ndarray:
    """Unit-variance noise [..., L, D], colored along axis -2 (time), independent elsewhere."""
    *lead, L, D = shape
    f = jnp.fft.rfftfreq(L)
    f = f.at[0].set(1.0 / L)
    amp = f ** (-beta / 2.0)  # [F]
    k1, k2 = jax.random.split(key)
    F = f.shape[0]
    re = jax.random.normal(k1, (*lead, D, F))
    im = jax.random.normal(k2, (*lead, D, F))
    im = im.at[..., 0].set(0.0)  # the f = 0 and (even L) Nyquist bins are real
    even = L % 2 == 0
    if even:
        im = im.at[..., -1].set(0.0)
    x = jnp.fft.irfft((re + 1j * im) * amp, n=L, axis=-1)  # [..., D, L]
    # Var x_n = (|X_0|^2 + 4 sum_k amp_k^2 + |X_nyq|^2) / L^2 over the bins of irfft
    inner = amp[1:-1] if even else amp[1:]
    var = (amp[0] ** 2 + 4.0 * jnp.sum(inner ** 2) + (amp[-1] ** 2 if even else 0.0)) / L ** 2
    return jnp.swapaxes(x / jnp.sqrt(var), -1, -2)


def spectral_slope(x, fmin_bin: int = 2, fmax_frac: float = 0.5):
    """Least-squares slope of log power vs log frequency of ``x [..., L]`` (averaged)."""
    L = x.shape[-1]
    p = jnp.mean(jnp.abs(jnp.fft.rfft(x, axis=-1)) ** 2, axis=tuple(range(x.ndim - 1)))
    f = jnp.fft.rfftfreq(L)
    sel = slice(fmin_bin, int(fmax_frac * L))
    lf, lp = jnp.log(f[sel]), jnp.log(p[sel])
    lf0 = lf - lf.mean()
    return float(jnp.sum(lf0 * (lp - lp.mean())) / jnp.sum(lf0 ** 2))
