"""Fixtures shared by the integration tests."""

import pytest

#: the small rendered single-reference set: a printed box, a bottle and a LineMOD shape
RENDERED_OBJECTS = ("ycb:cracker", "ycb:mustard", "lm:6")


@pytest.fixture(scope="session")
def render_small_set(tmp_path_factory):
    """``render(name, scenes, frames, seed) -> (BopDataset, refs)``: a small planar BOP test set of
    :data:`RENDERED_OBJECTS` rendered by the simulator, with its single-reference refs.json."""

    def render(name: str, *, scenes: int, frames: int, seed: int):
        from sinref_app.io.bop import BopDataset
        from sinref_app.io.bop_protocol import load_refs
        from sinref_app.sim.generate import SynthConfig, generate
        from sinref_app.sim.objects import resolve_objects

        out = tmp_path_factory.mktemp(name)
        cfg = SynthConfig(out=out, objects=tuple(resolve_objects(list(RENDERED_OBJECTS))), scenes=scenes,
                          frames=frames, seed=seed, split="test", workers=1, nonplanar_fraction=0.0)
        generate(cfg, progress=False)
        ds = BopDataset(out)
        return ds, load_refs(ds)

    return render
