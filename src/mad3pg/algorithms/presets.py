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

DDPG_FAMILY = ("mad3pg", "maddpg", "ddpg")

LEARNER_PRESETS: dict[str, tuple[tuple[str, ...], dict]] = {
    # name -> (the algorithms it applies to, learner options)
    "tuned": (
        DDPG_FAMILY,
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
    algos, options = LEARNER_PRESETS[name]
    values = ", ".join(f"{key} {value}" for key, value in options.items())
    return f"{'/'.join(algos)}: {values}"


def preset_options(name: str, algo: str) -> dict:
    """The learner options of preset ``name``; refused for an algorithm it does not cover."""
    if name not in LEARNER_PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(LEARNER_PRESETS)}")
    algos, options = LEARNER_PRESETS[name]
    if algo not in algos:
        raise ValueError(f"preset {name!r} applies to {', '.join(algos)}, not {algo}")
    return dict(options)


def preset_of(algo: str, learner: dict) -> str | None:
    """The preset whose every option ``learner`` (a config.json's) holds, if any."""
    for name, (algos, options) in LEARNER_PRESETS.items():
        if algo in algos and all(learner.get(k) == v for k, v in options.items()):
            return name
    return None
