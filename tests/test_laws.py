"""The law registry (coaxjax/laws.py): every entry is consistent with its module, its gains
TOML, tuning's relations and the reference loops, and everything that lists laws reads it."""

import importlib
import inspect

import pytest

from coaxjax import controllers as ctl
from coaxjax.laws import LAWS, NAMES, REGISTRY
from coaxjax.tune.parameterisation import relations
from coaxjax.validation import ConfigError


@pytest.mark.parametrize("spec", LAWS, ids=lambda s: s.name)
def test_entry_matches_its_module_gains_and_forms(spec):
    module = importlib.import_module(f"coaxjax.controllers.{spec.name}")
    assert spec.factory is getattr(module, f"make_{spec.name}")
    gains = ctl.default_gains(spec.name)  # configs/gains/<name>.toml, every field
    assert type(gains) is spec.gains and gains._fields == spec.gains._fields
    form = inspect.signature(spec.factory).parameters.get("form")
    forms = getattr(module, "FORMS", ())
    if form is None:  # a law without forms labels none
        assert not spec.form_labels and spec.printed_form is None
    else:
        assert set(spec.form_labels) == set(forms)  # every form says what the law is in it
        assert spec.printed_form in forms or spec.printed_form is None
        for f in spec.genuine_forms:
            assert type(ctl.default_gains(spec.name, f)) is spec.gains  # <name>_<form>.toml
    for f in (None, *forms):
        for field, kind, refs in spec.form_relations_of(f):
            assert kind in ("margin", "ratio")
            assert {field, *refs} <= set(spec.gains._fields)


def test_references_are_unique_and_implement_real_settings():
    refs = [s.reference for s in LAWS if s.reference is not None]
    assert len({r.id for r in refs}) == len(refs)
    for spec in LAWS:
        if spec.reference is None:
            continue
        params = inspect.signature(spec.factory).parameters
        assert set(spec.reference.settings) <= set(params) - {"model", "eps"}
        assert spec.reference.forms is None or "form" in spec.reference.settings


def test_the_registry_holds_the_papers_laws_as_they_were_listed():
    """Pinned literals: the seven laws in the paper's order, their labels, the forms shown
    beside the printed ones and tuning's relations, as the modules listed them by hand."""
    assert NAMES == ("pd", "pid", "nested_saturation", "smc", "smc2", "hosm",
                     "adaptive_backstepping")  # fmt: skip
    assert [s.label for s in LAWS] == ["PD", "PID", "Nested saturation", "Sliding mode",
                                       "Second-order SM", "High-order SM",
                                       "Adaptive backstepping"]  # fmt: skip
    from coaxjax.paper import GENUINE_FORMS

    assert list(GENUINE_FORMS) == ["smc2:super_twisting", "smc2:twisting", "hosm:levant"]
    assert relations("smc2", "paper") == relations("smc2", "twisting") == (
        ("beta1", "margin", ("beta2",)), ("L", "ratio", ("beta1", "beta2")))  # fmt: skip
    assert relations("hosm", "levant") == (("L", "ratio", ("alpha",)),)
    assert [s.reference.id for s in LAWS] == list(range(7))


def test_a_changed_law_source_drops_the_callers_numba_caches(tmp_path):
    """numba_laws.py is compiled into numba_loop's and numba_f32_loop's cached kernels: a
    changed numba_laws.py removes their cache files (Numba would not notice), once."""
    from coaxjax.bench import import_benchmarks

    import_benchmarks()
    from benchmarks import numba_laws

    names = ("numba_loop.realisation-1.py311.nbi", "numba_f32_loop._block-2.py311.1.nbc",
             "other.f-3.py311.nbi")  # fmt: skip
    files = [tmp_path / n for n in names]
    for f in files:
        f.write_text("x")
    (tmp_path / "numba_laws.sha256").write_text("the digest of another version")
    assert numba_laws.drop_stale_caller_caches(tmp_path)
    assert [f.exists() for f in files] == [False, False, True]  # only the callers' entries
    files[0].write_text("x")  # recompiled against this version: kept from now on
    assert not numba_laws.drop_stale_caller_caches(tmp_path) and files[0].exists()


def test_everything_that_lists_laws_reads_the_registry():
    from coaxjax.cli import DESCRIPTION, build_parser
    from coaxjax.paper import GENUINE_FORMS
    from coaxjax.plots.closed_loop import label, law_label

    assert list(ctl.CONTROLLERS) == list(NAMES) == [s.name for s in LAWS]
    assert ctl.GAINS == {s.name: s.gains for s in LAWS}
    assert ", ".join(NAMES) in DESCRIPTION.replace("\n", " ")
    sim = build_parser().parse_args(["simulate", "--out", "x"])
    assert sim.controller == "all"
    assert all(label(n) == REGISTRY[n].label for n in NAMES)
    assert law_label("smc2", "twisting") == REGISTRY["smc2"].form_labels["twisting"]
    assert law_label("pd", None) == "PD" and label("not_a_law") == "not_a_law"
    assert list(GENUINE_FORMS) == [f"{s.name}:{f}" for s in LAWS for f in s.genuine_forms]
    with pytest.raises(ConfigError, match="unknown controller"):
        ctl.law_spec("not_a_law")
    # tuning's relations are the registry's, per form
    assert relations("smc2", "paper") == REGISTRY["smc2"].relations
    assert relations("smc2", "super_twisting") == () == relations("pd")
    assert relations("hosm") == REGISTRY["hosm"].relations


def test_a_law_without_a_reference_loop_is_not_compared():
    from coaxjax.bench import import_benchmarks

    common = import_benchmarks()[0]
    with pytest.raises(NotImplementedError, match="no reference loop"):
        common.reference("not_a_law")
    assert common.reference("smc2").forms == ("paper",)
