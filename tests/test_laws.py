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
