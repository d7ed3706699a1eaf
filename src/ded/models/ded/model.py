"""The DED model: GE + ED + EP, calibration, TP (paper section III, DESIGN "The DED model").

Every agent of a scene is handled at once and equally; targets only decide what is scored and
whose losses count.
"""

from __future__ import annotations

from dataclasses import replace

import torch
import torch.nn.functional as F
from torch import Tensor

from ded.data.batch import Batch
from ded.data.road import road_context, road_context_dim
from ded.errors import DedError
from ded.models.base import LossTerms, Prediction, TrajectoryModel, scatter_modes
from ded.models.ded.base import base_paths, build_base, reference_velocity
from ded.models.ded.calibration import calibrate
from ded.models.ded.conditioning import EndpointConditioning
from ded.models.ded.config import DEDConfig
from ded.models.ded.decoder import TrajectoryDecoder
from ded.models.ded.endpoint import EndpointProposer, winner_takes_all_loss
from ded.models.ded.inputs import AgentInputs, CalibrationView, Candidates
from ded.models.ded.joint import JointRefiner, scene_neighbours
from ded.models.diffusion import (
    Denoiser,
    DiffusionConfig,
    GaussianDiffusion,
    GaussianKDE,
)
from ded.models.features import last_step_velocity, scaled_features
from ded.models.gaussian import bivariate_normal_log_prob
from ded.models.guidance import GuidanceExtractor
from ded.models.noise import KeyedNoise, batch_keys
from ded.models.overlaps import overlap_depth, resolve_scene_overlaps
from ded.models.standardiser import ResidualStandardiser


class DED(EndpointConditioning, TrajectoryModel):
    """Denoised Endpoint Distribution model.

    Args:
        config: the model configuration (its variant selects the paper's ablations).
    """

    name = "ded"
    most_likely = "the mode of highest calibrated probability"

    def __init__(self, config: DEDConfig) -> None:
        super().__init__()
        self.config = config
        context_dim = road_context_dim(config.road_context_last_second) if config.road_context else 0
        self.guidance = GuidanceExtractor(config.guidance, context_dim=context_dim)
        g = self.guidance.output_dim
        d = config.diffusion
        self.diffusion = GaussianDiffusion(
            d, Denoiser(g, hidden=d.hidden, depth=d.depth, conditioning=d.conditioning, step_embedding=d.step_embedding,
                        scene_attention=config.joint.scene_sampling, scene_heads=config.joint.scene_heads,
                        scene_width=config.joint.scene_width),
            event_shape=(2,),
        ) if config.use_ed else None
        self.proposer = (EndpointProposer(config.endpoint, config.num_modes, context_dim=context_dim)
                         if config.use_ep else None)
        use_endpoint = config.use_ep or config.use_ed
        self.decoder = TrajectoryDecoder(config.decoder, g, use_endpoint=use_endpoint)
        # `ded-joint`: the decoded futures refined by the neighbours' (None: TP's output as it is)
        self.joint = JointRefiner(config.joint, g, config.decoder.min_sigma_m) if config.joint.rounds else None
        # a fitted model whose path the network refines (``DEDConfig.base``; None: constant velocity's)
        self.base = build_base(config.base)
        # the endpoint representation (CV residual by default), standardised by train statistics
        self.standardiser = ResidualStandardiser("endpoint", config.endpoint_representation == "cv_residual")
        # the (x, y) std of the noise on the true endpoint TP is trained with; fitted to EP's error
        self.register_buffer("endpoint_noise", torch.tensor(config.regime.endpoint_noise_m, dtype=torch.float32))
        if not config.variant == "full":
            self.name = f"ded-{config.variant}"
            self.most_likely = "one mode" if self.num_modes == 1 else "the mode of highest probability"
        if config.joint.reads_neighbours:  # on top of ded-ahead: the registry's `ded-joint`
            self.name = f"{self.name}-joint" + ("" if config.road_context else "-without-road-context")
        elif config.road_context:
            self.name = f"{self.name}-ahead"

    def final_regime(self) -> bool:
        return self.steps >= self.config.regime.mse_warmup_steps

    def regime_change(self, step: int) -> str | None:
        if step == self.config.regime.mse_warmup_steps and step > 0:
            return f"step {step}: TP loss switched from MSE warm-up to the exact Gaussian NLL"
        return None

    @property
    def num_modes(self) -> int:
        return self.config.num_modes if (self.config.use_ep or self.config.use_ed) else 1

    def diffusion_settings(self) -> DiffusionConfig | None:
        return self.config.diffusion if self.config.use_ed else None

    # ----------------------------------------------------------------- representation
    def encode_endpoint(self, endpoint_m: Tensor, velocity: Tensor) -> Tensor:
        """Endpoint (..., 2) m -> the standardised representation (CV residual by default)."""
        return self.standardiser.encode(endpoint_m, velocity)

    def decode_endpoint(self, representation: Tensor, velocity: Tensor) -> Tensor:
        """Inverse of ``encode_endpoint``; velocity broadcasts over sample axes: (A, 2) with (A, M, 2)."""
        return self.standardiser.decode(representation, velocity)

    # ----------------------------------------------------------------- shared encoding
    def road_context(self, batch: Batch) -> Tensor | None:
        """The road context of every agent (B, N, C) when the model reads it (``ded.data.road``), else None."""
        if not self.config.road_context:
            return None
        return road_context(batch, last_second=self.config.road_context_last_second)

    def guidance_inputs(self, batch: Batch) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """GE's inputs: features (B, N, 16, 7), position (B, N, 2), velocity (B, N, 2), agent_valid (B, N)."""
        features = scaled_features(batch.history, batch.history_valid, tuple(self.config.guidance.feature_scales))
        velocity = last_step_velocity(batch.history, batch.history_valid)  # (B, N, 2) m/s
        return features, batch.position, velocity, batch.agent_valid

    def encode(self, batch: Batch, select: Tensor, noise_seed: int | None = None,
               scene_wide: bool | None = None) -> AgentInputs:
        """Step 1 of inference, encode the scene: GE over every agent of the scenes, then the selected
        agents (B, N) bool flattened (with their keyed noise when ``noise_seed`` is given). A model whose
        predictions depend on the other agents' (``ded-joint``, ``joint.resolve_overlaps``) keeps every agent
        as a row and marks the selected; ``scene_wide`` overrides that (the loss: only the joint stages)."""
        scene_wide = self.config.joint.scene_wide if scene_wide is None else scene_wide
        grid = batch.agent_valid if scene_wide else select
        noise = None if noise_seed is None else KeyedNoise(batch_keys(batch, noise_seed)[grid])
        base = None if self.base is None else base_paths(self.base, batch)
        inputs = self.encode_scene(batch.history, batch.history_valid, batch.position, batch.agent_valid, grid,
                                   self.road_context(batch), noise, base)
        return replace(inputs, grid=grid, selected=select[grid] if scene_wide else None)

    def encode_scene(self, history: Tensor, history_valid: Tensor, position: Tensor, agent_valid: Tensor,
                     select: Tensor | None = None, context: Tensor | None = None, noise=None,
                     base: Tensor | None = None) -> AgentInputs:
        """``encode`` from the scene's tensors: history (B, N, 16, 2) m, history_valid (B, N, 16), position
        (B, N, 2) m, agent_valid (B, N), the road context (B, N, C) of a model that reads it; ``select``
        (B, N) bool, or None for every agent of the grid (all of them valid: the exported graph's one
        scene); ``noise`` the selected agents' sampling noise (``KeyedNoise`` or the graph's given x_T);
        ``base`` (B, N, 25, 2) the base model's paths, which a model with a base needs."""
        if (base is None) != (self.base is None):
            raise ValueError("the base model's paths must be given exactly when the model has a base "
                             f"(this one: {self.config.base})")
        features = scaled_features(history, history_valid, tuple(self.config.guidance.feature_scales))
        velocity = last_step_velocity(history, history_valid)  # (B, N, 2) m/s
        guidance, _ = self.guidance(features, position, velocity, agent_valid, context)
        rows = (lambda x: x.flatten(0, 1)) if select is None else (lambda x: x[select])  # noqa: E731
        neighbours = None
        if self.config.joint.reads_neighbours:
            agents = agent_valid if select is None else select
            neighbours = scene_neighbours(position, velocity, agents, self.config.joint)
        return AgentInputs(rows(features), rows(history_valid), rows(velocity), rows(guidance), noise,
                           None if context is None else rows(context), neighbours=neighbours,
                           base=None if base is None else rows(base))

    @torch.no_grad()
    def endpoint_proposals(self, batch: Batch) -> Tensor:
        """EP's K candidate endpoints (B, N, K, 2) in metres: from each agent's own history only."""
        if self.proposer is None:
            raise ValueError(f"the {self.config.variant} model has no EP module")
        features, _, velocity, agent_valid = self.guidance_inputs(batch)
        context = self.road_context(batch)
        context = None if context is None else context[agent_valid]
        proposals, _ = self.proposer(features[agent_valid], batch.history_valid[agent_valid], context)
        out = proposals.new_zeros(*agent_valid.shape, *proposals.shape[1:])
        reference = velocity if self.base is None else reference_velocity(base_paths(self.base, batch))
        out[agent_valid] = self.decode_endpoint(proposals, reference[agent_valid])
        return out

    def _guidance_for(self, head: str, guidance: Tensor) -> Tensor:
        return guidance.detach() if head in self.config.regime.stop_gradient else guidance

    # ----------------------------------------------------------------- candidates and calibration
    def propose(self, inputs: AgentInputs) -> tuple[Tensor, Tensor]:
        """EP's K candidate endpoints (A, K, 2) in metres relative to each agent, and their logits (A, K)."""
        proposals, logits = self.proposer(inputs.features, inputs.valid, inputs.context)
        return self.decode_endpoint(proposals, inputs.reference), logits

    def sample_endpoints(self, inputs: AgentInputs, at_least: int = 1) -> Tensor:
        """ED's M endpoint samples (A, M, 2) in metres (M from the model's sampler, raised to ``at_least``
        where it is fewer), drawn from ``inputs.noise`` when it is given."""
        assert self.diffusion is not None
        settings = self._sampler_settings(at_least)
        cond = self._guidance_for("ed", inputs.guidance)
        scene = inputs.neighbours if self.config.joint.scene_sampling else None
        samples = self.diffusion.sample(cond, settings, noise=inputs.noise, scene=scene)
        return self.decode_endpoint(samples, inputs.reference)

    def sample_density(self, inputs: AgentInputs, at_least: int = 1) -> tuple[Tensor, GaussianKDE]:
        """ED's M endpoint samples (A, M, 2) in metres (``sample_endpoints``) and their kernel density."""
        samples_m = self.sample_endpoints(inputs, at_least)
        return samples_m, GaussianKDE(samples_m, floor=self._sampler_settings(at_least).bandwidth_floor_m)

    def _sampler_settings(self, at_least: int = 1) -> DiffusionConfig:
        settings = self.config.diffusion
        return replace(settings, num_samples=at_least) if settings.num_samples < at_least else settings

    def calibrated_probs(self, nll: Tensor, logits: Tensor | None) -> Tensor:
        """The candidates' probabilities (A, K) from their NLL (A, K) under ED's density and EP's logits,
        by the model's calibration (``calibrate``)."""
        cal = self.config.calibration
        return calibrate(nll, logits, cal.temperature, cal.logit_weight)

    def calibration_view(self, inputs: AgentInputs) -> CalibrationView:
        """Everything the full model's calibration reads, with ED's density itself (for figures)."""
        endpoints, logits = self.propose(inputs)  # (A, K, 2), (A, K)
        samples, density = self.sample_density(inputs)
        return CalibrationView(endpoints, logits, -density.log_prob(endpoints), samples, density)

    def scored_proposals(self, inputs: AgentInputs) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """What the full model's calibration reads: EP's K endpoints (A, K, 2) m, their logits (A, K),
        their NLL under ED's density (A, K), and ED's M samples (A, M, 2) m."""
        view = self.calibration_view(inputs)
        return view.endpoints, view.logits, view.nll, view.samples

    def candidates(self, inputs: AgentInputs) -> Candidates:
        """Step 2 of inference, propose and calibrate: the K endpoints of each agent and their
        probabilities, by the variant's rule, with the model's sampler (``set_sampler`` / ``sampling``
        change it)."""
        cfg = self.config
        k = cfg.num_modes
        if cfg.use_ep and cfg.use_ed:  # the paper's calibration
            endpoints, logits, nll, _ = self.scored_proposals(inputs)
            probs = self.calibrated_probs(nll, logits)
        elif cfg.use_ep:  # variant 2: EP alone
            endpoints, logits = self.propose(inputs)
            probs = torch.softmax(logits, dim=-1)
        else:  # variant 1: the K highest-density ED samples (so at least K of them)
            samples, density = self.sample_density(inputs, at_least=k)
            nll = -density.log_prob(samples)  # (A, M)
            order = nll.argsort(dim=-1)[:, :k]
            endpoints = samples.gather(1, order[..., None].expand(-1, -1, 2))
            probs = calibrate(nll.gather(1, order), None, cfg.calibration.temperature, 0.0)
        return Candidates(endpoints, probs, probs.argmax(dim=-1))

    def decode(self, inputs: AgentInputs, endpoints: Tensor | None, probs: Tensor | None = None
               ) -> tuple[Tensor, Tensor, Tensor]:
        """Step 3 of inference, decode paths: TP's trajectory for each of the given endpoints (A, K, 2) m
        (None for variant 3: one path per agent): mu (A, K, 25, 2) m, sigma (A, K, 25, 2) m, rho (A, K, 25).
        ``probs`` (A, K) are the candidates' probabilities: ``ded-joint``'s refinement reads each neighbour's
        most likely one of the first K paths (the endpoints may hold more, as the diagnostics decode)."""
        guidance = self._guidance_for("tp", inputs.guidance)
        mu, sigma, rho = self.decoder(inputs.features, inputs.valid, guidance, inputs.velocity, endpoints, inputs.base)
        if self.joint is None:
            return mu, sigma, rho
        if probs is None or inputs.neighbours is None:
            raise ValueError("the joint stage needs the candidates' probabilities and the scene's neighbours")
        return self.joint(mu, sigma, rho, probs, guidance, inputs.velocity, inputs.neighbours)

    # ----------------------------------------------------------------- the base model
    def fit_base(self, train_batches, val_batches, threads: int = 1, seed: int = 0, log=lambda line: None) -> dict | None:
        """Fit the base model (``DEDConfig.base``) before the first step; None for a model without one."""
        if self.base is None:
            return None
        # as `ded train --model idm|gbt` fits it: train targets, its rules, early stopping and spread on val
        return {"base": self.config.base, **self.base.fit(train_batches, val_batches, threads=threads, seed=seed, log=log)}

    def fit_statistics(self, batches, partition: str = "train") -> dict | None:
        """The endpoint statistics on the targets of ``partition``: residuals from constant velocity, or
        with a base model from the base's (fitted) endpoint."""
        if self.base is None:
            return super().fit_statistics(batches, partition)
        base = self.base
        return self.standardiser.fit(batches, partition, reference=lambda batch, mask: reference_velocity(
            base_paths(base, batch)[mask]))

    # ----------------------------------------------------------------- inference
    def forward(self, batch: Batch, select: Tensor | None = None, noise_seed: int | None = None) -> Prediction:
        """K modes for the ``select``ed agents (default: every agent), by the three public steps ``encode``,
        ``candidates`` and ``decode``: GE always sees every agent of the scene, ED, EP and TP run only
        for the selected ones (the others get padding: zeros and uniform probabilities), except in a
        model that reads other agents' outputs (``ded-joint``), which predicts every agent."""
        select = batch.agent_valid if select is None else select & batch.agent_valid
        inputs = self.encode(batch, select, noise_seed)
        if self.config.use_ep or self.config.use_ed:
            cands = self.candidates(inputs)
            endpoints, probs = cands.endpoints, cands.probs
        else:
            endpoints, probs = None, inputs.features.new_ones(inputs.features.shape[0], 1)
        mu, sigma, rho = self.decode(inputs, endpoints, probs)
        prediction = scatter_modes(inputs.grid, mu, sigma, rho, probs)
        if self.config.joint.resolve_overlaps:
            prediction, _ = resolve_scene_overlaps(prediction, batch, inputs.grid, self.config.joint.resolve_modes)
        return prediction

    # ----------------------------------------------------------------- training
    def loss(self, batch: Batch, partition: str = "train") -> LossTerms:
        """The joint loss ``w_ED L_ED + w_EP L_EP + w_TP L_TP`` over the targets of ``partition``
        (the regime: ``RegimeConfig``)."""
        cfg, regime = self.config, self.config.regime
        mask = batch.target_mask(partition)
        inputs = self.encode(batch, mask, scene_wide=cfg.joint.reads_neighbours)  # overlaps: inference only
        # the targets' rows (``ded-joint`` decodes every agent of the scene; its loss is the targets')
        targets = inputs if inputs.selected is None else inputs.subset(inputs.selected, detach=False)
        zero = inputs.features.new_zeros(())
        if targets.features.shape[0] == 0:
            return LossTerms(zero, {"ed": zero, "ep": zero, "tp": zero}, 0)
        future = batch.future[mask]  # (A, 25, 2)
        endpoint_m = future[:, -1]
        target = self.encode_endpoint(endpoint_m, targets.reference)  # (A, 2) standardised

        loss_ed = loss_ep = zero
        if cfg.use_ed:
            loss_ed = self.diffusion.loss(target, self._guidance_for("ed", targets.guidance),
                                          scene=self._targets_scene(batch, mask))
        if cfg.use_ep:
            ep_inputs = targets.features if "ep" not in regime.stop_gradient else targets.features.detach()
            ep_context = targets.context if targets.context is None or "ep" not in regime.stop_gradient else (
                targets.context.detach())
            proposals, logits = self.proposer(ep_inputs, targets.valid, ep_context)
            loss_ep, _ = winner_takes_all_loss(proposals, logits, target, cfg.endpoint.ce_weight)

        condition, own_share = None, zero
        if cfg.use_ep or cfg.use_ed:
            condition, own = (self._training_condition(inputs, endpoint_m) if inputs.selected is None else
                              self._scene_condition(inputs, endpoint_m))
            own_share = zero + own.float().mean()
        one = inputs.features.new_ones(inputs.features.shape[0], 1)  # the single condition's probability
        mu, sigma, rho = self.decode(inputs, None if condition is None else condition[:, None], one)
        loss_overlap = (self.overlap_loss(batch, inputs, mu[:, 0]) if cfg.joint.overlap_weight > 0 else zero)
        mu, sigma, rho = inputs.chosen(mu)[:, 0], inputs.chosen(sigma)[:, 0], inputs.chosen(rho)[:, 0]
        if self.final_regime():
            loss_tp = -bivariate_normal_log_prob(mu, sigma, rho, future).mean()
        else:
            loss_tp = F.mse_loss(mu, future)
        total = (regime.weight_ed * loss_ed + regime.weight_ep * loss_ep + regime.weight_tp * loss_tp
                 + cfg.joint.overlap_weight * loss_overlap)
        parts = {"ed": loss_ed.detach(), "ep": loss_ep.detach(), "tp": loss_tp.detach(), "own_endpoints": own_share,
                 **({"overlap": loss_overlap.detach()} if cfg.joint.overlap_weight > 0 else {}),
                 "noise_x": self.endpoint_noise[0].detach().clone(), "noise_y": self.endpoint_noise[1].detach().clone()}
        return LossTerms(total, parts, int(mask.sum()))

    def overlap_loss(self, batch: Batch, inputs: AgentInputs, mu: Tensor) -> Tensor:
        """The penalty on the scene's decoded futures ``mu`` (A, 25, 2) m, one per row of ``inputs`` (every
        agent of the scenes: ``ded-joint``), where their footprints meet a neighbour's (``joint.overlap_weight``):
        the overlap depth (``overlap_depth``, m) summed over every listed neighbour and step, halved, per agent
        and step: a pair that lists each other (a leader and its follower, as a rule) counts once in full, a
        pair that only one of the two lists among its nearest counts half. The recorded futures all but never
        overlap (0.00-0.01 % of agents), so the penalty asks next to nothing of the truth; agents without a
        length or width take no part; the pairs are the joint stage's neighbours (the window, the nearest few)."""
        neighbours = inputs.neighbours
        if neighbours is None or inputs.grid is None:
            raise ValueError("the overlap penalty needs every agent of the scene decoded, with its neighbours")
        length, width = batch.lengths()[inputs.grid], batch.widths()[inputs.grid]  # (A,) NaN unknown
        centre = (torch.zeros(batch.agent_valid.shape[0], dtype=torch.bool, device=mu.device)
                  if batch.centre_positions is None else batch.centre_positions.to(mu.device))[neighbours.scene]
        behind = torch.where(centre, 0.0, length / 2)
        points = mu + batch.position[inputs.grid].to(mu.dtype)[:, None]  # each agent's frame -> the scene's
        rows = torch.arange(mu.shape[0], device=mu.device)[:, None].expand_as(neighbours.index)
        first, second = rows[neighbours.valid], neighbours.index[neighbours.valid]  # (P,) i lists j
        sized = length.isfinite() & width.isfinite()
        keep = sized[first] & sized[second]
        first, second = first[keep], second[keep]
        pair = lambda x: torch.stack([x[first], x[second]], dim=1).to(mu.dtype)  # noqa: E731
        depth = overlap_depth(points[first], points[second], pair(length), pair(width), pair(behind))
        return depth.sum() / (2 * mu.shape[0] * mu.shape[1])

    def describe(self) -> dict:
        """What is printed beside a result: variant, K, sampler, endpoint statistics (and the joint stages
        of ``ded-joint``)."""
        joint = self.config.joint
        extra = {"joint": {"rounds": joint.rounds, "scene_sampling": joint.scene_sampling,
                           "resolve_overlaps": joint.resolve_overlaps}
                 | ({"resolve_modes": joint.resolve_modes} if joint.resolve_overlaps else {})} if joint.scene_wide else {}
        return extra | {
            "variant": self.config.variant,
            "road_context": self.config.road_context,
            "road_context_last_second": self.config.road_context_last_second,
            "k": self.num_modes,
            "sampler": self.sampler_description(),
            "decoder": {"attention": self.config.decoder.attention, "prior": self.config.decoder.prior},
            "base": self.config.base,
            "calibration": {"temperature": self.config.calibration.temperature,
                            "logit_weight": self.config.calibration.logit_weight},
            "trained_steps": self.steps,
            "endpoint_representation": self.config.endpoint_representation,
            "endpoint_mean": self.standardiser.mean.tolist(),
            "endpoint_std": self.standardiser.std.tolist(),
        }


def is_full_ded(model: object) -> bool:
    """Whether ``model`` is a full DED (EP and ED: the paper's model, with or without the road context)."""
    return isinstance(model, DED) and model.config.use_ep and model.config.use_ed


def require_full_ded(model: object, needs: str, source: str | None = None) -> DED:
    """``model`` when it is a full DED, else a user error: ``needs`` says what needs it ("the diagnostics
    need"), ``source`` the checkpoint it came from, where there is one."""
    if not is_full_ded(model):
        held = getattr(model, "name", type(model).__name__)
        raise DedError(f"{f'{source}: ' if source else ''}{needs} a full DED checkpoint (EP and ED); "
                       f"this one holds {held}.")
    return model
