"""Learning: environments, reward models, curriculum, PPO trainer, reports.

Importing ``training`` registers the gymnasium id ``uavnav/IndoorNav-v0`` when gymnasium is
installed (the companion-computer install has no gymnasium and never needs it).
"""

try:  # registration needs gymnasium; the companion install has none
    import gymnasium as _gym  # noqa: F401
except ImportError:  # pragma: no cover - exercised by the companion install
    pass
else:
    from training.envs import register as _register

    _register()
