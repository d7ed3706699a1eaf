"""The endpoint TP is conditioned on in training (``RegimeConfig``): DED's methods for it, apart from the model."""

from __future__ import annotations

import torch
from torch import Tensor

from ded.data.batch import Batch
from ded.models.ded.inputs import AgentInputs
from ded.models.ded.joint import scene_neighbours
from ded.models.diffusion import SamplerChange, SceneNeighbours
from ded.models.features import last_step_velocity


class EndpointConditioning:
    """What ``DED.loss`` conditions TP on: a mix of the model's own calibrated endpoints and the perturbed
    truth (``_training_condition``), for every agent of the scene in ``ded-joint`` (``_scene_condition``),
    and the neighbours its scene denoiser is trained with (``_targets_scene``). Mixed into ``DED``."""

    def _training_condition(self, inputs: AgentInputs, endpoint_m: Tensor) -> tuple[Tensor, Tensor]:
        """The endpoint TP is conditioned on in training, per target (A, 2), and which targets got
        their own calibrated endpoint (A,) bool; the others get the truth plus the noise.

        The own endpoints are computed as at test time (eval mode, no gradient: dropout off); while
        training, their error updates the noise's moving average (``fit_noise``).
        """
        regime = self.config.regime
        own = torch.rand(endpoint_m.shape[0], device=endpoint_m.device) < regime.own_endpoint_share
        condition = endpoint_m + torch.randn_like(endpoint_m) * self.endpoint_noise.to(endpoint_m.dtype)
        if own.any():
            chosen = self._calibrated_choice(inputs, own)  # (R, 2)
            condition = condition.index_put((own.nonzero().squeeze(1),), chosen)
            if regime.fit_noise and self.training:
                error = (chosen - endpoint_m[own]).square().mean(dim=0)  # (2,) mean squared error per axis
                m = regime.noise_momentum
                self.endpoint_noise.copy_((m * self.endpoint_noise.square() + (1 - m) * error).sqrt())
        return condition, own

    def _scene_condition(self, inputs: AgentInputs, endpoint_m: Tensor) -> tuple[Tensor, Tensor]:
        """``_training_condition`` for a model that decodes every agent of the scene (``ded-joint``): the
        condition of every row (A, 2), and which targets got their own calibrated endpoint (T,) bool.

        The targets' rows as ``_training_condition``'s; every other agent, whose future is no label
        (outside the partition, or not in view for 5 s), gets its own calibrated endpoint, as at test time.
        """
        regime = self.config.regime
        selected = inputs.selected
        own = torch.rand(endpoint_m.shape[0], device=endpoint_m.device) < regime.own_endpoint_share
        truth = endpoint_m + torch.randn_like(endpoint_m) * self.endpoint_noise.to(endpoint_m.dtype)
        needs_own = (~selected).index_put((selected.nonzero().squeeze(1),), own)  # (A,)
        condition = truth.new_zeros(selected.shape[0], 2)
        condition[selected] = truth
        if needs_own.any():
            condition[needs_own] = self._calibrated_choice(inputs, needs_own)
        if own.any() and regime.fit_noise and self.training:
            error = (condition[selected][own] - endpoint_m[own]).square().mean(dim=0)  # (2,) per axis
            m = regime.noise_momentum
            self.endpoint_noise.copy_((m * self.endpoint_noise.square() + (1 - m) * error).sqrt())
        return condition, own

    def _targets_scene(self, batch: Batch, mask: Tensor) -> SceneNeighbours | None:
        """The neighbours among the ``mask``ed targets (the agents whose endpoints are labels) that a scene
        denoiser is trained with; None for a denoiser without scene attention."""
        if not self.config.joint.scene_sampling:
            return None
        velocity = last_step_velocity(batch.history, batch.history_valid)  # (B, N, 2) m/s
        return scene_neighbours(batch.position, velocity, mask, self.config.joint)

    @torch.no_grad()
    def _calibrated_choice(self, inputs: AgentInputs, rows: Tensor) -> Tensor:
        """The most likely calibrated endpoint (R, 2) of the ``rows`` of ``inputs``, computed in eval
        mode (dropout off) with the training-time sampler, detached."""
        regime = self.config.regime
        # a scene sampler draws the whole scene at once: every row, then the asked-for ones
        subset = inputs.subset(rows) if inputs.neighbours is None else inputs.detached()
        modules = [m for m in (self.proposer, self.diffusion) if m is not None]
        states = [m.training for m in modules]
        for m in modules:
            m.eval()
        sampler = SamplerChange(num_samples=regime.train_num_samples, sample_steps=regime.train_sample_steps)
        try:
            if self.config.use_ed:
                with self.sampling(sampler):
                    cands = self.candidates(subset)
            else:  # variant 2 does not sample
                cands = self.candidates(subset)
        finally:
            for m, state in zip(modules, states, strict=True):
                m.train(state)
        chosen = cands.endpoints[torch.arange(len(cands.best), device=cands.best.device), cands.best]
        return chosen if inputs.neighbours is None else chosen[rows]
