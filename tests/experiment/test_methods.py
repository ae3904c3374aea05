"""The methods table: every method named in the config has a spec, and resolve() applies each spec's defaults."""

from __future__ import annotations

from typing import get_args

import pytest

from teamgail.errors import TeamGailError
from teamgail.experiment.config import Method, TrainConfig, resolve
from teamgail.experiment.methods import METHODS, method_spec, methods_with_channel


def test_every_config_method_has_a_spec() -> None:
    assert set(get_args(Method)) == set(METHODS)
    assert all(name == spec.name for name, spec in METHODS.items())
    with pytest.raises(TeamGailError, match="unknown method 'gail'"):
        method_spec("gail")


# method -> (comm_channel, model.comm, discriminator, reconstruction λ1, bc) resolved on pcp-5x5 (easy preset)
# and on pcp-10x10 (medium: online BC, λ1 0.01) — the thesis' baselines as §5.2 and Appendix A set them up.
D, E = "differentiable", "discrete"
EXPECTED = {
    "rl": ((E, "concat", None, None, None), (E, "attention", None, None, None)),
    "ours": ((D, "concat", "mixed", 0.1, "none"), (D, "attention", "mixed", 0.01, "online")),
    "nocomm-lfd": ((D, "none", "local", 0.0, "none"), (D, "none", "local", 0.0, "online")),
    "comm-lfd": ((E, "none", "local", 0.0, "none"), (E, "none", "local", 0.0, "online")),
    "control": ((D, "concat", "mixed", 0.1, "none"), (D, "attention", "mixed", 0.01, "none")),
}


@pytest.mark.parametrize("method", sorted(EXPECTED))
def test_resolve_applies_the_methods_defaults(method: str) -> None:
    for env, want in zip(("pcp-5x5", "pcp-10x10"), EXPECTED[method]):
        cfg = resolve(TrainConfig(env=env, method=method))  # type: ignore[arg-type]
        im = cfg.imitation
        got = (cfg.comm_channel, cfg.model.comm, im.discriminator, im.reconstruction, im.bc)
        assert got == want, (method, env)
        assert cfg.uses_demos == METHODS[method].needs_demos


def test_channel_refusals_name_the_methods_that_have_it() -> None:
    assert methods_with_channel("discrete") == ["rl", "comm-lfd"]
    with pytest.raises(TeamGailError, match="only available with method 'rl' or 'comm-lfd'"):
        resolve(TrainConfig(method="ours", comm_channel="discrete"))
    with pytest.raises(TeamGailError, match="'comm-lfd' talks only through the discrete channel"):
        resolve(TrainConfig(method="comm-lfd", comm_channel="differentiable"))
