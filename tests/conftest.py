"""Shared fixtures. Tests run on the CPU in float32 unless they enter `jax.enable_x64(True)`."""

import os

import pytest

os.environ.setdefault("JAX_PLATFORMS", "cpu")

# Share compiled programs between tests (and test runs) through JAX's persistent cache.
os.environ.setdefault(
    "JAX_COMPILATION_CACHE_DIR", os.path.join(os.path.dirname(__file__), "..", ".jax_cache")
)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")


@pytest.fixture
def refused_untouched(tmp_path, capsys):
    """check(text, key): a sweep file of `text` makes `coaxjax sweep` exit 2 with one line
    naming `key`, and an output directory holding a user's summary.json is left as it was."""
    from coaxjax.cli import main

    def check(text: str, key: str) -> None:
        path = tmp_path / "bad.toml"
        path.write_text(text)
        out = tmp_path / "out"
        out.mkdir(exist_ok=True)
        (out / "summary.json").write_text("precious")
        assert main(["sweep", str(path), "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and key in err, err
        assert sorted(p.name for p in out.iterdir()) == ["summary.json"]
        assert (out / "summary.json").read_text() == "precious"

    return check
