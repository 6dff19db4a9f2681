import os

import pytest

# Keep torch-free, display-free and reproducible; highway-env imports pygame for rendering.
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")


@pytest.fixture(scope="session")
def intersection_observation():
    """The first privileged observation of intersection seed 0 (the closed loop is closed again)."""
    from map_sim.rollout import ClosedLoop
    from map_sim.scenarios import get_scenario

    loop = ClosedLoop(get_scenario("intersection-v1"))
    loop.reset(0)
    obs = loop.observe(privileged=True)
    loop.close()
    return obs


@pytest.fixture(scope="session")
def small_spd(tmp_path_factory):
    """A one-sequence SPD root exported from intersection seed 1 (read-only: copy to change)."""
    from map_sim.dair.export import export_spd

    root = tmp_path_factory.mktemp("small-spd") / "root"
    export_spd("intersection-v1", 1, 1, root)
    return root
