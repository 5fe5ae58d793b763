import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import _xla_opt  # noqa: E402  (pytest puts tests/, this conftest's folder, on sys.path)

if _flags := _xla_opt.with_flag(os.environ.get("XLA_FLAGS", "")):
    os.environ["XLA_FLAGS"] = _flags  # before JAX starts its backend, which reads it once

import jax  # noqa: E402

jax.config.update("jax_platforms", "cpu")
