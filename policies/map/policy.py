"""MapPolicy: the MAP network behind the Policy protocol (observation -> plan)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np
import torch

from map_sim.types import Observation, Plan
from map_sim.v2x.fusion import fused_bev
from policies.map.checkpoint import load_checkpoint
from policies.map.model import MapNet, MapOutput

def packaged_checkpoint(name: str) -> Path:
    """Path of the checkpoint file ``name`` shipped in the package."""
    return Path(str(resources.files("policies.map") / "checkpoints" / name))


def shipped_checkpoint(policy: str = "map") -> Path:
    """The weights the registered policy ``policy`` ships (``MapPolicy.shipped_weights``)."""
    from map_sim.policy import GROUP
    from map_sim.registry import load_entry_point

    return load_entry_point(GROUP, policy).shipped_weights()


class MapPolicy:
    """MAP planner. Non-privileged: it sees the BEV raster, CAN bus and command only.

    Each plan's ``info`` carries the fusion weight ``alpha`` and the predicted map masks
    ``map_masks`` ((4, h, w) probabilities at the mask resolution) for recorders and studies.
    """

    name = "map"
    fusion = "adaptive"
    cooperative = "none"  # the V2X payload fused into the input BEV (v2x.fusion.fused_bev)
    shipped_file: str | None = "map-small-intersection.safetensors"  # None: weights only from --checkpoint
    needs_privileged = False
    # How the shipped weights were made (``map-sim policies``, the model card).
    shipped_recipe = (
        "DAgger chain, 8 rounds and a consolidation round (dagger-8-consolidated), intersection-v2 train seeds "
        "1000-1199 and 1400-2359 (train maps only), tracker law v3"
    )

    def __init__(self, checkpoint: str | Path | None = None, threads: int | None = None) -> None:
        """``threads``: torch intra-op threads; None leaves the process's setting (an executor's
        worker sets it so that workers × threads fit the cores)."""
        self.checkpoint = Path(checkpoint) if checkpoint else self.shipped_weights()
        if threads is not None:
            torch.set_num_threads(threads)
        self.model, self.info = load_checkpoint(self.checkpoint)
        if self.model.cfg.fusion != self.fusion:
            raise ValueError(f"{self.checkpoint}: trained with fusion {self.model.cfg.fusion!r}, not {self.fusion!r}")
        if self.model.cfg.cooperative != self.cooperative:
            raise ValueError(f"{self.checkpoint}: trained with cooperative input {self.model.cfg.cooperative!r}, "
                             f"not {self.cooperative!r}")

    @classmethod
    def shipped_weights(cls) -> Path:
        """The file this head ships (``shipped_file``), which the harness reaches through the
        policy's entry point; FileNotFoundError for a head that ships none yet."""
        if cls.shipped_file is None:
            raise FileNotFoundError(f"no shipped checkpoint for {cls.name}: pass --checkpoint "
                                    f"(train one with map-sim chain --head {cls.name})")
        return packaged_checkpoint(cls.shipped_file)

    @property
    def bev_channels(self) -> int:
        """How many BEV channels the network reads (6 for one trained with ``--bev-signals``)."""
        return self.model.cfg.bev_channels

    @classmethod
    def from_model(cls, model: MapNet, name: str = "map") -> MapPolicy:
        """Wrap an in-memory model (tests, training-time evaluation)."""
        policy = cls.__new__(cls)
        policy.name, policy.checkpoint, policy.info = name, None, {}
        policy.fusion, policy.cooperative = model.cfg.fusion, model.cfg.cooperative
        policy.model = model.eval()
        return policy

    def reset(self, seed: int) -> None:
        pass

    def act(self, observation: Observation) -> Plan:
        return self.act_batch([observation])[0]

    def act_batch(self, observations: list[Observation]) -> list[Plan]:
        """Plans for several observations, batched as the model's config says (``MapNet.plan``)."""
        cfg = self.model.cfg
        bev = np.stack([fused_bev(o) if cfg.cooperative != "none" else o.bev for o in observations])
        if bev.shape[1:] != (cfg.bev_channels, cfg.bev_size, cfg.bev_size):
            hint = "; a model trained with the signals channel needs --bev-signals" if bev.shape[1] != cfg.bev_channels else ""
            raise ValueError(
                f"{self.name}: BEV shape {bev.shape[1:]}, model expects "
                f"{(cfg.bev_channels, cfg.bev_size, cfg.bev_size)}{hint}"
            )
        out: MapOutput = self.model.plan(
            torch.from_numpy(bev > 0).float(),
            torch.from_numpy(np.stack([o.can_bus.vector() for o in observations])),
            torch.tensor([o.command for o in observations], dtype=torch.long),
        )
        masks = torch.sigmoid(out.mask_logits[-1]).numpy() if out.mask_logits else None
        return [
            Plan(
                out.traj[k].numpy().astype(np.float64),
                info={"alpha": float(out.alpha[k]), **({"map_masks": masks[k]} if masks is not None else {})},
            )
            for k in range(len(observations))
        ]


class MapNoPomPolicy(MapPolicy):
    """Ablation: without Plan-enhancing Online Mapping (alpha = 1)."""

    name, fusion = "map-no-pom", "no_pom"
    shipped_file = "map-no-pom-small-intersection.safetensors"
    shipped_recipe = "round 0 only (expert data, 8 epochs), intersection-v2 train seeds 1000-1199 (train maps only), tracker law v2 (not like for like with map's round 0, law v3)"


class MapNoEpPolicy(MapPolicy):
    """Ablation: without Ego-status-guided Planning (alpha = 0)."""

    name, fusion = "map-no-ep", "no_ep"
    shipped_file = "map-no-ep-small-intersection.safetensors"
    shipped_recipe = "round 0 only (expert data, 8 epochs), intersection-v2 train seeds 1000-1199 (train maps only), tracker law v2 (not like for like with map's round 0, law v3)"


class AdMlpPolicy(MapPolicy):
    """Baseline: the plan from the ego status and command alone, in the manner of AD-MLP
    (Zhai et al., 2023); it never looks at the BEV (tested)."""

    name, fusion = "ad-mlp", "ego_mlp"
    shipped_file = "ad-mlp-small-intersection.safetensors"
    shipped_recipe = "DAgger chain, 8 rounds (dagger-8), intersection-v2 train seeds 1000-1199 and 1400-2359 (train maps only), tracker law v3"


class Univ2xHeadPolicy(MapPolicy):
    """Baseline head: map queries and ego embedding concatenated, MLP-fused, then over BEV."""

    name, fusion = "univ2x-head", "univ2x"
    shipped_file = "univ2x-head-small-intersection.safetensors"
    shipped_recipe = (
        "DAgger chain, 8 rounds and a consolidation round (dagger-8-consolidated, map's recipe), intersection-v2 train "
        "seeds 1000-1199 and 1400-2359 (train maps only), tracker law v3"
    )


class MapSumoPolicy(MapPolicy):
    """MAP trained on SUMO's signalised junctions (``sumo-intersection`` train maps), whose BEV
    has the signals channel: run it with ``--bev-signals``."""

    name = "map-sumo"
    shipped_file = "map-small-sumo-intersection.safetensors"
    shipped_recipe = (
        "DAgger chain, 8 rounds (dagger-8), sumo-intersection-v1 train seeds 1000-2359 (train maps only), "
        "with the BEV's signals channel (--bev-signals), tracker law v3"
    )


class MapOccPolicy(MapPolicy):
    """Collision-aware MAP: MAP with a light agent branch (the other agents' future occupancy,
    cross-attended by the planning query), as the paper's future work proposes."""

    name, fusion = "map-occ", "occ"
    shipped_file = "map-occ-small-intersection.safetensors"
    shipped_recipe = (
        "DAgger chain, 8 rounds and a consolidation round (dagger-8-consolidated, map's recipe), intersection-v2 train seeds "
        "1000-1199 and 1400-2359 (train maps only), tracker law v3"
    )


class MapPaperPolicy(MapPolicy):
    """MAP at the ``paper`` config's size (UniV2X's planner: 256-d, 8 heads, 3 layers, 100 × 100
    masks); refuses weights of another size."""

    name, fusion = "map-paper", "adaptive"
    shipped_file = None
    shipped_recipe = "none shipped yet: --checkpoint from map-sim chain --head map-paper (recipe paper-round0)"

    def __init__(self, checkpoint: str | Path | None = None, threads: int | None = None) -> None:
        super().__init__(checkpoint, threads)
        if self.model.cfg.name != "paper":
            raise ValueError(f"{self.checkpoint}: a {self.model.cfg.name!r} config, not 'paper'")


class MapV2xBevPolicy(MapPolicy):
    """Cooperative MAP, early fusion: the roadside unit's BEV, received over the V2X link and
    moved into the ego frame, added to the ego's BEV (run it with ``--v2x bev``)."""

    name, cooperative = "map-v2x-bev", "bev"
    shipped_file = "map-v2x-bev-small-intersection.safetensors"
    shipped_recipe = (
        "DAgger chain, 8 rounds and a consolidation round (dagger-8-consolidated, map's recipe), intersection-v2 train "
        "seeds 1000-1199 and 1400-2359 (train maps only), the roadside unit's BEV fused over an ideal link, tracker law v3"
    )


class MapV2xBoxesPolicy(MapPolicy):
    """Cooperative MAP, late fusion: the unit's detected boxes drawn into the ego's current
    agents layer (run it with ``--v2x boxes``)."""

    name, cooperative = "map-v2x-boxes", "boxes"
    shipped_file = "map-v2x-boxes-small-intersection.safetensors"
    shipped_recipe = (
        "DAgger chain, 8 rounds and a consolidation round (dagger-8-consolidated, map's recipe), intersection-v2 train "
        "seeds 1000-1199 and 1400-2359 (train maps only), the roadside unit's boxes fused over an ideal link, tracker law v3"
    )


class MapV2xMapPolicy(MapPolicy):
    """Cooperative MAP fed the unit's map: its drivable area added to the ego's road-surface
    channel and its dividers and boundaries to the lane markings (``v2x.fusion.MAP_TO_BEV``;
    run it with ``--v2x map``)."""

    name, cooperative = "map-v2x-map", "map"
    shipped_file = "map-v2x-map-small-intersection.safetensors"
    shipped_recipe = (
        "DAgger chain, 8 rounds and a consolidation round (dagger-8-consolidated, map's recipe), intersection-v2 train "
        "seeds 1000-1199 and 1400-2359 (train maps only), the roadside unit's map fused over an ideal link, tracker law v3"
    )


class Univ2xHeadV2xBevPolicy(Univ2xHeadPolicy):
    """The UniV2X-style head with the unit's BEV added to the ego's (``--v2x bev``)."""

    name, cooperative = "univ2x-head-v2x-bev", "bev"
    shipped_file = "univ2x-head-v2x-bev-small-intersection.safetensors"
    shipped_recipe = (
        "DAgger chain, 8 rounds and a consolidation round (dagger-8-consolidated, map's recipe), intersection-v2 train "
        "seeds 1000-1199 and 1400-2359 (train maps only), the roadside unit's BEV fused over an ideal link, tracker law v3"
    )


class Univ2xHeadV2xBoxesPolicy(Univ2xHeadPolicy):
    """The UniV2X-style head with the unit's boxes drawn into the ego's agents layer (``--v2x boxes``)."""

    name, cooperative = "univ2x-head-v2x-boxes", "boxes"
    shipped_file = "univ2x-head-v2x-boxes-small-intersection.safetensors"
    shipped_recipe = (
        "DAgger chain, 8 rounds and a consolidation round (dagger-8-consolidated, map's recipe), intersection-v2 train "
        "seeds 1000-1199 and 1400-2359 (train maps only), the roadside unit's boxes fused over an ideal link, tracker law v3"
    )
