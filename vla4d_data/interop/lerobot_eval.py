"""``vla4d lerobot-eval ARGS``: LeRobot's own ``lerobot-eval`` (``--env.type=libero``), offline.

``lerobot-eval`` imports LIBERO without preparing it: hf-libero then asks for a config path on stdin (an
``EOFError`` in a batch job), and with a config it looks for its assets under ``~/.cache/libero/assets`` and
tries to download them (``get_assets_path`` ignores the config's ``assets`` entry). vla4d already prepares
both for its own environments (``sim.libero_modules``: the config file and the installed asset package);
this runs LeRobot's evaluation in the same process after that, with the arguments unchanged. Its vector
envs are created in this process (one env) or forked from it (several), so they inherit the setup.
"""

from __future__ import annotations

import sys


def run(argv: list[str]) -> None:
    """Runs ``lerobot-eval`` with ``argv`` after vla4d's LIBERO setup (see module doc)."""
    from vla4d_data import sim

    sim.libero_modules()  # LIBERO's config and asset paths, offline: what lerobot-eval lacks
    from lerobot.scripts.lerobot_eval import main

    sys.argv = ["lerobot-eval", *argv]
    main()
