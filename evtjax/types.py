"""Pytree types shared by the stages. Frozen dataclasses registered with JAX; array fields are
`jax.Array`, static sizes are plain ints (meta fields). Shapes are given per field, without the
leading batch axes that vmap adds."""

from __future__ import annotations

import dataclasses

import jax

# --- region ----------------------------------------------------------------------------------

# --- perception ------------------------------------------------------------------------------

# --- physics ---------------------------------------------------------------------------------
