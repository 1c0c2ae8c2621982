"""Named learner settings beside the paper's Table 2 defaults: ``mad3pg train --preset NAME``
and ``mad3pg reproduce --preset NAME``. Pure data (no torch), so the report can tell a tuned
run from its ``config.json`` alone.

``tuned``: the DDPG family's settings chosen by the study in ``experiments/ddpg_tuned.py``
(every variant tried, with its seeds: ``results/ddpg_tuned.md``), variant ``lr1e-3_ln_rs_w750``:
Adam lr 1e-3 for actors and critics, layer norm in the critics, and a start that keeps the
untrained actors out of the loop (learning from transition 6,400, uniformly random actions
through 750 critic-only updates). The faithful default is left alone.
"""

from __future__ import annotations

from mad3pg.algorithms.catalogue import DDPG, METHODS, family

LEARNER_PRESETS: dict[str, tuple[str, dict]] = {
    # name -> (the family of methods it applies to, learner options)
    "tuned": (
        DDPG,
        {
            "lr_actor": 1e-3,
            "lr_critic": 1e-3,
            "critic_layer_norm": True,
            "learning_starts": 6_400,
            "random_start": True,
            "critic_warmup": 750,
        },
    ),
}


def describe(name: str) -> str:
    applies_to, options = LEARNER_PRESETS[name]
    values = ", ".join(f"{key} {value}" for key, value in options.items())
    return f"{'/'.join(family(applies_to))}: {values}"


def _covers(applies_to: str, algo: str) -> bool:
    return algo in METHODS and METHODS[algo].family == applies_to


def preset_options(name: str, algo: str) -> dict:
    """The learner options of preset ``name``; refused for an algorithm it does not cover."""
    if name not in LEARNER_PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(LEARNER_PRESETS)}")
    applies_to, options = LEARNER_PRESETS[name]
    if not _covers(applies_to, algo):
        raise ValueError(f"preset {name!r} applies to {', '.join(family(applies_to))}, not {algo}")
    return dict(options)


def preset_of(algo: str, learner: dict) -> str | None:
    """The preset whose every option ``learner`` (a config.json's) holds, if any."""
    for name, (applies_to, options) in LEARNER_PRESETS.items():
        if _covers(applies_to, algo) and all(learner.get(k) == v for k, v in options.items()):
            return name
    return None
