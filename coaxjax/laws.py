"""The law registry: one `LawSpec` per attitude law, the single place a law is declared.

Everything that lists laws takes them from `LAWS` (in this order): the factories and gain
classes of `coaxjax.controllers`, the display labels of plots and tables, the CLI help, the
rows of `coaxjax paper`, the gain relations of tuning and the reference loops of the benchmark
(benchmarks/). Adding a law is its module, one entry here and its gains TOML
(configs/gains/<name>.toml); docs/architecture.md walks through it. No JAX here: the
law modules are imported when a factory or gain class is first asked for.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

# A gain relation built into tuning's parameterisation (coaxjax.tune.parameterisation):
#   (field, "margin", (lower,)):   field = lower + (start_field - start_lower) exp(theta)
#   (field, "ratio", (f1, ...)):   field = (f1 + ...) (start_field / (start_f1 + ...)) exp(theta)
Relation = tuple[str, str, tuple[str, ...]]


@dataclass(frozen=True)
class Reference:
    """How the independent reference loops (benchmarks/numpy_loop.py, numba_loop.py,
    numba_f32_loop.py) implement a law: `id` dispatches the Numba kernels, `gains` are the gain
    names in the kernels' column order (checked against the law's Gains fields), `settings`
    the factory keywords they implement, `forms` the forms they implement (None: every form)."""

    id: int
    gains: tuple[str, ...]
    settings: tuple[str, ...] = ()
    forms: tuple[str, ...] | None = None


@dataclass(frozen=True)
class LawSpec:
    """One attitude law.

    name: registry name (CLI, configs, results); the law lives in coaxjax/controllers/<name>.py
    as `make_<name>(model, *, eps, **settings) -> Controller` (`factory`) with the gain NamedTuple
    class `gains_class` (`gains`; default gains in configs/gains/<name>.toml, other forms in
    <name>_<form>.toml); label: display name; printed_form: the form that is the
    paper's law as printed where that differs from the genuine law (None: the law has no forms
    or is printed as it is); form_labels: display name per form (what the law is in that form);
    relations: the gain relations tuning keeps, in evaluation order; form_relations: forms whose
    gains obey other relations; reference: its reference-loop implementation (None: none).
    """

    name: str
    gains_class: str
    label: str
    printed_form: str | None = None
    form_labels: dict[str, str] = field(default_factory=dict)
    relations: tuple[Relation, ...] = ()
    form_relations: dict[str, tuple[Relation, ...]] = field(default_factory=dict)
    reference: Reference | None = None

    @property
    def factory(self) -> Callable[..., Any]:
        """make_<name> of coaxjax.controllers.<name> (imported on first use: this module stays
        free of JAX, so the CLI's help and the plots read the registry without it)."""
        module = importlib.import_module(f"coaxjax.controllers.{self.name}")
        return getattr(module, f"make_{self.name}")

    @property
    def gains(self) -> type:
        """The law's gain NamedTuple class (`gains_class` of its module)."""
        module = importlib.import_module(f"coaxjax.controllers.{self.name}")
        return getattr(module, self.gains_class)

    def form_label(self, form: str | None) -> str:
        """Display name in `form` (a form without its own label: the law's label)."""
        return self.form_labels.get(form, self.label) if form is not None else self.label

    def form_relations_of(self, form: str | None) -> tuple[Relation, ...]:
        """The gain relations in `form` (None or a form without its own: `relations`)."""
        return self.form_relations.get(form, self.relations) if form is not None else self.relations

    @property
    def genuine_forms(self) -> tuple[str, ...]:
        """The forms shown beside the printed law (every labelled form but `printed_form`)."""
        if self.printed_form is None:
            return ()
        return tuple(f for f in self.form_labels if f != self.printed_form)


LAWS: tuple[LawSpec, ...] = (
    LawSpec("pd", "PDGains", "PD", reference=Reference(0, ("kp", "kd"))),
    LawSpec(
        "pid",
        "PIDGains",
        "PID",
        reference=Reference(1, ("kp", "ki", "kd"), ("anti_windup", "tracking_time")),
    ),
    LawSpec(
        "nested_saturation",
        "NestedSaturationGains",
        "Nested saturation",
        reference=Reference(2, ("k1", "k2", "a1", "a2_margin"), ("feedforward",)),
    ),
    LawSpec("smc", "SMCGains", "Sliding mode", reference=Reference(3, ("k1", "beta1"))),
    LawSpec(
        "smc2",
        "SMC2Gains",
        "Second-order SM",
        printed_form="paper",
        form_labels={
            "paper": "Second-order SM, (30) as printed (1-sliding)",
            "super_twisting": "Super-twisting (2-sliding)",
            "twisting": "Twisting (2-sliding)",
        },
        # reaching condition beta1 - beta2 > |k_* w| / I (smc2.py, form "paper"; the twisting
        # form's beta1 - beta2 > C); Levant-1's L must follow the steps of s' (paper) or bound
        # |s''| <= beta1 + beta2 + C (twisting): it scales with beta1 + beta2 (smc2_*.toml)
        relations=(("beta1", "margin", ("beta2",)), ("L", "ratio", ("beta1", "beta2"))),
        # super-twisting's beta1 = 1.5 sqrt(C), beta2 = 1.1 C are tied to C, not to each other
        # (beta2 > beta1 is normal there), and it has no differentiator (L unused): free gains
        form_relations={"super_twisting": ()},
        reference=Reference(4, ("k1", "beta1", "beta2", "L"), ("form", "n_sub"), forms=("paper",)),
    ),
    LawSpec(
        "hosm",
        "HOSMGains",
        "High-order SM",
        printed_form="paper_continuous",
        form_labels={
            "paper_continuous": "High-order SM, (34) as printed (continuous)",
            "levant": "Levant 3-sliding (HOSM)",
        },
        # Levant-2's L bounds |s'''| = alpha |psi| (hosm.py): it scales with alpha
        relations=(("L", "ratio", ("alpha",)),),
        reference=Reference(5, ("k1", "alpha", "lam", "L"), ("form", "realization", "n_sub")),
    ),
    LawSpec(
        "adaptive_backstepping",
        "AdaptiveBacksteppingGains",
        "Adaptive backstepping",
        reference=Reference(6, ("k1", "k2", "gamma"), ("kw_max",)),
    ),
)

REGISTRY: dict[str, LawSpec] = {spec.name: spec for spec in LAWS}
NAMES: tuple[str, ...] = tuple(REGISTRY)
