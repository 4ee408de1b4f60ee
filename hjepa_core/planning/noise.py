"""Temporally correlated sampling noise for CEM: Gaussian noise whose power spectrum falls as 1/f^beta.

White noise (beta = 0, the paper's CEM) draws every step of a candidate independently, so a long candidate
is a random walk that wanders near its start: over a 16-step horizon almost no sample makes a detour
that first leaves and then comes back. iCEM (Pinneri et al., 2020, "Sample-efficient cross-entropy
method for real-time planning") samples colored noise instead: with beta around 2 consecutive steps are
correlated and a sample is a smooth path that can go somewhere and turn. Each step still has unit
variance, so `std` keeps its meaning.
"""

from __future__ import annotations

import math

import torch


def colored_noise(shape: tuple[int, ...], beta: float, generator: torch.Generator, device: torch.device,
                  dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Unit-variance noise of `shape` [..., H, A], correlated along H with power spectral density 1/f^beta.

    Built in the frequency domain: independent complex Gaussians scaled by f^(-beta/2) (the zero frequency
    takes the lowest nonzero one's scale), brought back with an inverse real FFT and divided by the
    resulting standard deviation, which is known in closed form.
    """
    *lead, horizon, action_dim = shape
    if beta == 0.0 or horizon < 2:
        return torch.randn(shape, generator=generator, device=device, dtype=dtype)
    freqs = torch.fft.rfftfreq(horizon, device=device, dtype=torch.float64)
    freqs[0] = freqs[1]
    scale = freqs.pow(-beta / 2.0)  # [F]
    draw = (*lead, action_dim, freqs.numel())
    real = torch.randn(draw, generator=generator, device=device, dtype=torch.float64) * scale
    imag = torch.randn(draw, generator=generator, device=device, dtype=torch.float64) * scale
    imag[..., 0] = 0.0  # the DC and (even H) Nyquist terms of a real signal are real: give them the full
    real[..., 0] *= math.sqrt(2.0)  # variance in the real part instead
    if horizon % 2 == 0:
        imag[..., -1] = 0.0
        real[..., -1] *= math.sqrt(2.0)
    signal = torch.fft.irfft(torch.complex(real, imag), n=horizon)  # [..., A, H]
    # Var(signal_t) = (4 / H^2) * sum_k w_k scale_k^2, with w = 1/2 for the real-only terms (DC, even-H
    # Nyquist) and 1 for the others: the same at every t
    weights = scale.pow(2)
    weights[0] /= 2.0
    if horizon % 2 == 0:
        weights[-1] /= 2.0
    sigma = 2.0 * math.sqrt(float(weights.sum())) / horizon
    return (signal / sigma).transpose(-1, -2).to(dtype).contiguous()
