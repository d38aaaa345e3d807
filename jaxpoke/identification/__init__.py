"""Friction identification from poke logs; the public API is `jaxpoke.identify`.

Modules: closed_form (the paper's eq. 32, 33, mu_s), data (logs as padded fit
arrays and input checks), model (theta -> predicted rest poses and their
Jacobian), solver (robust LM fit, vmappable), api (identify, identify_batch),
online (per-poke updates), track (mu_d and mass from the camera's slide tracks).
"""
