"""SlotTransport: f_enc -> f_slot -> f_dec -> transport -> f_rec, trained by reconstruction alone."""

from __future__ import annotations

import torch
from torch import nn

from slotctl.models.config import TransportConfig
from slotctl.models.depth import depth_target
from slotctl.models.recount import recount
from slotctl.models.slot_attention import MIN_SCALE, SlotAttention, SoftPositionEmbed, centres, frames, log_share


class Encoder(nn.Module):
    """f_enc: I (B, 3, H, W) -> W (B, h*w, c), a stride-2 CNN with a soft position embedding; h = H / 2. With
    cfg.depth_input the CNN sees [2I - 1, t] (B, 4, H, W), t = depth_target(d) (0 where the camera gave no reading).

    Returns (W, W_keys): slot attention's values come from W; its keys from the same MLP applied to the features
    with the position embedding scaled by the buffer key_pos (cfg.key_position False): 0 once trained, so slots
    compete for pixels by what they show, not where they are, and slot i keeps its object wherever it moves; 1 at
    the start of training, where position breaks the slots' symmetry (docs/architecture.md, SlotTransport)."""

    def __init__(self, cfg: TransportConfig):
        super().__init__()
        c, h = cfg.enc_channels, cfg.image_size // 2
        self.cnn = nn.Sequential(
            nn.Conv2d(3 + cfg.depth_input, c, 5, stride=2, padding=2), nn.ReLU(inplace=True),
            nn.Conv2d(c, c, 5, padding=2), nn.ReLU(inplace=True),
            nn.Conv2d(c, c, 5, padding=2), nn.ReLU(inplace=True),
        )
        self.pos = SoftPositionEmbed(c, h, h)
        self.mlp = nn.Sequential(nn.LayerNorm(c), nn.Linear(c, c), nn.ReLU(inplace=True), nn.Linear(c, c))
        self.key_position, self.depth_input = cfg.key_position, cfg.depth_input
        self.register_buffer("key_pos", torch.zeros(()))  # set by training (--key-fade); in the checkpoint
        self.register_load_state_dict_pre_hook(_key_pos_default)

    def forward(self, img: torch.Tensor, depth: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """img (B, 3, H, W) in [0, 1]; depth (B, H, W) uint16 mm, needed with cfg.depth_input."""
        x = img * 2 - 1
        if self.depth_input:
            if depth is None:
                raise ValueError("this model encodes RGB-D: its frames' depth is needed (collect --depth)")
            t, valid = depth_target(depth, img.device)
            x = torch.cat([x, (t * valid).to(x.dtype)], dim=1)
        x = self.cnn(x).permute(0, 2, 3, 1)  # channels last
        pos = self.pos.embedding()
        w = self.mlp((x + pos).flatten(1, 2))
        return w, None if self.key_position else self.mlp((x + self.key_pos * pos).flatten(1, 2))


def _key_pos_default(module, state_dict, prefix, *args) -> None:
    """Checkpoints from before --key-fade have no key_pos: their keys saw no position (0)."""
    state_dict.setdefault(prefix + "key_pos", torch.zeros(()))


class Decoder(nn.Module):
    """f_dec: z_i -> (Phi^i (m, H, W), alpha logit (1, H, W)), a spatial broadcast decoder shared by all slots.

    z_i is broadcast to a g x g grid (g = H / 2^n, n = cfg.dec_upsamples) with a position embedding, then three
    layers of widths c, c, m + 1: the last n of them 4x4 transposed convs of stride 2, the ones before 3x3 convs.
    cfg.dec_refine: widths c, c, 16, then a 3x3 conv to m + 1 at full resolution.
    With cfg.slot_frames z_i = [z, p, s] and the embedding is Linear((x - p) / s): the slot drawn in its own frame,
    so one shape is learned once, wherever the object is (Invariant Slot Attention, Biza et al. 2023)."""

    def __init__(self, cfg: TransportConfig):
        super().__init__()
        d, c, ups = cfg.slot_dim, cfg.dec_channels, cfg.dec_upsamples
        self.g = g = cfg.image_size // 2 ** ups
        self.d, self.slot_frames = d, cfg.slot_frames
        if cfg.slot_frames:
            self.rel = nn.Linear(2, d)
            self.register_buffer("coords", centres(g, g), persistent=False)
        else:
            self.pos = SoftPositionEmbed(d, g, g)
        out = cfg.feat_dim + 1
        widths, layers = [d, c, c, 16 if cfg.dec_refine else out], []
        for i in range(3):
            up = i >= 3 - ups
            layers += [nn.ConvTranspose2d(widths[i], widths[i + 1], 4, stride=2, padding=1) if up
                       else nn.Conv2d(widths[i], widths[i + 1], 3, padding=1), nn.ReLU(inplace=True)]
        if cfg.dec_refine:
            layers.append(nn.Conv2d(16, out, 3, padding=1))
        else:
            layers.pop()  # the last layer's outputs are Phi and the logit: no ReLU
        self.net = nn.Sequential(*layers)

    def forward(self, slots: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """slots (B, K, cfg.z_dim) -> Phi (B, K, m, H, W), logits (B, K, 1, H, W), contiguous: masks broadcast over
        channels with unit inner stride, the fast path for the transport's elementwise products."""
        b, k, d = slots.shape[0], slots.shape[1], self.d
        if self.slot_frames:
            p = slots[:, :, None, None, d:d + 2]  # (B, K, 1, 1, 2): the slot's centre
            s = slots[:, :, None, None, d + 2:].clamp(min=MIN_SCALE)  # (B, K, 1, 1, 2): its spread
            # z broadcast on the g x g grid plus Linear((x - p) / s): (B, K, g, g, d) -> (B K, g, g, d)
            x = (slots[:, :, None, None, :d] + self.rel((self.coords - p) / s)).flatten(0, 1)
        else:
            x = self.pos(slots.reshape(b * k, 1, 1, d).expand(-1, self.g, self.g, -1))  # (B K, g, g, d)
        out = self.net(x.permute(0, 3, 1, 2).contiguous(memory_format=torch.channels_last)).contiguous()
        out = out.reshape(b, k, *out.shape[1:])  # (B, K, m + 1, H, W)
        return out[:, :, :-1], out[:, :, -1:]


class Reconstructor(nn.Module):
    """f_rec: a slot's (transported) feature map Phi^i -> its RGB R^i (and depth D^i with cfg.depth_target), per
    pixel (cfg.rec_kernel 1) or with a 3x3 context (3)."""

    def __init__(self, cfg: TransportConfig):
        super().__init__()
        m, k, self.c = cfg.feat_dim, cfg.rec_kernel, cfg.out_channels
        self.net = nn.Sequential(nn.Conv2d(m, m, k, padding=k // 2), nn.ReLU(inplace=True), nn.Conv2d(m, self.c, 1))

    def forward(self, phi: torch.Tensor) -> torch.Tensor:
        """(B, K, m, H, W) -> (B, K, 3 [+ 1 depth], H, W)."""
        b, k = phi.shape[:2]
        return self.net(phi.flatten(0, 1)).contiguous().reshape(b, k, self.c, *phi.shape[-2:])


def _glorot(m: nn.Module) -> None:
    """Glorot-uniform weights and zero biases (the reference implementation's defaults): torch's default init
    shrinks activations ~3x per layer, so a 4-layer decoder starts with near-identical slots and flat masks."""
    if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d, nn.Linear)):
        nn.init.xavier_uniform_(m.weight)
        if m.bias is not None:
            nn.init.zeros_(m.bias)


def transport(phi_s: torch.Tensor, m_s: torch.Tensor, phi_t: torch.Tensor, m_t: torch.Tensor,
              mix: float = 1.0) -> torch.Tensor:
    """Phi_{T<-S}^i = (1 - M_T^i)(1 - M_S^i) Phi_S^i + M_T^i Phi_T^i: source features where neither mask is, target's inside M_T.

    mix < 1 fades it in from the plain decode: (1 - mix) Phi_T + mix Phi_{T<-S}, computed as one-channel weights on
    Phi_S and Phi_T, mix (1 - M_T)(1 - M_S) and 1 - mix + mix M_T, so the fade costs no more than the transport."""
    return (mix * (1 - m_t) * (1 - m_s)) * phi_s + ((1 - mix) + mix * m_t) * phi_t


def compose(rgb: torch.Tensor, masks: torch.Tensor) -> torch.Tensor:
    """I_hat = sum_i M^i R^i over slots: (B, K, 3, H, W), (B, K, 1, H, W) -> (B, 3, H, W)."""
    return (masks * rgb).sum(dim=1)


def slot_masks(logits: torch.Tensor) -> torch.Tensor:
    """M^i = softmax over slots of the alpha logits, kept in the logits' dtype (bf16 under autocast)."""
    return torch.softmax(logits.float(), dim=1).to(logits.dtype)


class KeepGate(nn.Module):
    """f_keep: z_i -> keep logit l_i; slot i is in use where l_i > 0 (AdaSlot, Fan et al. 2024). In training the
    decision is a hard Gumbel-sigmoid draw, 1[sigmoid(l + g) > 1/2], with the soft draw's gradient
    (straight-through)."""

    OPEN = 3.0  # the last bias at the start: every slot in use (sigmoid 0.95) until the sparsity term says otherwise

    def __init__(self, d: int):
        super().__init__()
        self.d = d
        self.drawing = True  # False: training keeps every slot (the slots bind first; train/transport.py keep_delay)
        self.net = nn.Sequential(nn.Linear(d, d), nn.ReLU(inplace=True), nn.Linear(d, 1))

    def reset(self) -> None:
        nn.init.constant_(self.net[-1].bias, self.OPEN)

    def logit(self, slots: torch.Tensor) -> torch.Tensor:
        """slots (B, K, z_dim) -> l (B, K), from the appearance entries alone."""
        return self.net(slots[..., :self.d]).squeeze(-1).float()

    def forward(self, slots: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """slots (B, K, z_dim) -> (keep weights (B, K): 0 or 1, straight-through in training; keep logits l)."""
        logit = self.logit(slots)
        if not self.training:
            return (logit > 0).float(), logit
        if not self.drawing:
            return torch.ones_like(logit), logit
        u = torch.rand_like(logit).clamp(1e-6, 1 - 1e-6)
        soft = torch.sigmoid(logit + u.log() - (-u).log1p())
        return (soft > 0.5).float() + soft - soft.detach(), logit


def slot_effect(masks: torch.Tensor, rgb: torch.Tensor) -> torch.Tensor:
    """d_i = MSE(I_hat_{-i}, I_hat), I_hat_{-i} = (I_hat - M^i R^i) / (1 - M^i) the image without slot i (the others'
    masks renormalised over its pixels), both clamped to [0, 1]: (B, K, 1, H, W), (B, K, 3, H, W) -> (B, K)."""
    drawn = (masks * rgb).float()
    recon = drawn.sum(1, keepdim=True)
    without = (recon - drawn) / (1 - masks.float()).clamp_min(1e-6)
    return ((without.clamp(0, 1) - recon.clamp(0, 1)) ** 2).mean((2, 3, 4))


def slot_area(masks: torch.Tensor) -> torch.Tensor:
    """a_i = the share of pixels where slot i is front-most (argmax_j M^j = i): (B, K, 1, H, W) -> (B, K)."""
    front = masks.argmax(1).flatten(1)  # (B, H W)
    return torch.nn.functional.one_hot(front, masks.shape[1]).float().mean(1)


def in_use_rule(masks: torch.Tensor, rgb: torch.Tensor, tau: float, area: float = 0.0) -> torch.Tensor:
    """(B, K) bool: slot i in use where d_i > tau (slot_effect), or a_i > area (slot_area, with area > 0: a slot that
    owns pixels but draws what the others would, a white arm over a white table), or d_i is the frame's largest."""
    d = slot_effect(masks, rgb)
    use = (d > tau) | (d == d.amax(1, keepdim=True))
    return use | (slot_area(masks) > area) if area > 0 else use


def kept_masks(masks: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
    """M^i restricted to the slots in use: k_i M^i / sum_j k_j M^j, (B, K, 1, H, W) and keep weights (B, K)."""
    m = masks * keep[:, :, None, None, None].to(masks.dtype)
    return m / m.sum(dim=1, keepdim=True).clamp_min(1e-6)


ARM_GROW = 2  # pixels the silhouette is widened by in attention for --slots auto's arm slot (RobotCue)


class RobotCue:
    """Slot s is the robot's (cfg.cue_slot: 0 with the gate, the target cue's arm_slot with --slots auto): logits of
    slot s += log r, r the robot's own silhouette (B, H, W) in [0, 1] pooled to the logits' grid, in slot attention
    (B, K, N) and in f_dec's alpha (B, K, 1, H, W): slot s may take only the robot's pixels and competes there as any
    slot does. In attention r is first widened by `grow` pixels (the arm slot's: ARM_GROW), so the tokens at its edge
    and of its shadow stay its. Without a silhouette (None) nothing is added."""

    def __init__(self, slot: int, grow: int = 0):
        self.slot, self.grow = slot, grow

    def _bias(self, r: torch.Tensor, k: int) -> torch.Tensor:
        """(B, *S) silhouette -> (B, K, *S) logits: log r on slot s (log_share: FLOOR where r = 0), 0 on the others."""
        out = r.new_zeros(r.shape[0], k, *r.shape[1:])
        out[:, self.slot] = log_share(r)
        return out

    def attention(self, robot: torch.Tensor, side: int, k: int) -> torch.Tensor:
        """(B, H, W) -> (B, K, side * side): the bias on slot attention's logits over f_enc's side x side tokens."""
        r = robot[:, None].float()
        if self.grow:
            r = nn.functional.max_pool2d(r, 2 * self.grow + 1, 1, self.grow)
        return self._bias(nn.functional.adaptive_avg_pool2d(r, side)[:, 0].flatten(1), k)

    def alpha(self, robot: torch.Tensor, k: int) -> torch.Tensor:
        """(B, H, W) -> (B, K, 1, H, W): the bias on f_dec's alpha logits."""
        return self._bias(robot.float(), k)[:, :, None]

    def in_view(self, use: torch.Tensor, robot: torch.Tensor) -> torch.Tensor:
        """--slots auto: the slots in use (B, K) with slot s in use exactly where its silhouette has a pixel."""
        use = use.clone()
        use[:, self.slot] = (robot.flatten(1).amax(1) > 0).to(use.dtype)
        return use


class SlotTransport(nn.Module):
    """Slots z_{1:K} of an image, per-slot masks M^i and reconstructions R^i; with a source image, the transport."""

    def __init__(self, cfg: TransportConfig):
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        self.f_enc = Encoder(cfg)
        self.f_slot = SlotAttention(cfg.num_slots, cfg.slot_dim, cfg.enc_channels, iters=cfg.iters, bilevel=cfg.bilevel,
                                    sampled=cfg.sampled_init)
        self.f_dec = Decoder(cfg)
        self.f_rec = Reconstructor(cfg)
        self.f_keep = KeepGate(cfg.slot_dim) if cfg.adaptive else None
        self.apply(_glorot)
        if self.f_keep is not None:
            self.f_keep.reset()
        if cfg.slot_frames:
            h = cfg.image_size // 2
            self.register_buffer("token_coords", centres(h, h).flatten(0, 1), persistent=False)

    def _cue(self, robot: torch.Tensor | None) -> RobotCue | None:
        """The robot cue on cfg.cue_slot where the model has one and a silhouette (B, H, W) is given, else None."""
        if robot is None or self.cfg.cue_slot < 0:
            return None
        return RobotCue(self.cfg.cue_slot, 0 if self.cfg.gated else ARM_GROW)

    def slots(self, img: torch.Tensor, robot: torch.Tensor | None = None,
              depth: torch.Tensor | None = None) -> torch.Tensor:
        """z_{1:K} (B, K, cfg.z_dim) of images (B, 3, H, W) in [0, 1]; with slot_frames [z, p, s], the frame from
        the last iteration's attention over f_enc's tokens. robot: the robot's silhouettes (B, H, W), for the cue's
        slot (cfg.cue_slot); depth: the frames' depth (B, H, W) mm, for an RGB-D encoder (cfg.depth_input).
        --slots auto at inference: recounted (models/recount.py)."""
        w, w_keys = self.f_enc(img, depth)
        cue = self._cue(robot)
        bias = None if cue is None else cue.attention(robot, img.shape[-1] // 2, self.cfg.num_slots)
        z = self.attend(w, w_keys, bias)
        if self.cfg.in_use_tau > 0 and not self.training and (self.cfg.seed_error > 0 or self.cfg.merge_gain > 0):
            z = recount(self, img, z, (w, w_keys, bias), robot)
        return z

    def attend(self, w: torch.Tensor, w_keys: torch.Tensor | None, bias: torch.Tensor | None) -> torch.Tensor:
        """f_slot over f_enc's tokens -> z (B, K, z_dim), with slot_frames its frame [p, s] appended."""
        z, attn = self.f_slot(w, keys=w_keys, bias=bias)
        return torch.cat([z, frames(attn, self.token_coords)], dim=-1) if self.cfg.slot_frames else z

    def alpha(self, slots: torch.Tensor, robot: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """f_dec's maps Phi^i and alpha logits, the robot cue added to cfg.cue_slot's where a silhouette is given."""
        phi, logits = self.f_dec(slots)
        cue = self._cue(robot)
        if cue is not None:
            logits = logits + cue.alpha(robot, self.cfg.num_slots).to(logits.dtype)
        return phi, logits

    def decode(self, slots: torch.Tensor, robot: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Inference from slots alone (S = T): masks (B, K, 1, H, W), per-slot RGB (B, K, 3, H, W), image (B, 3, H, W);
        with cfg.depth_target its depth target (B, 1, H, W) too."""
        phi, logits = self.alpha(slots, robot)
        masks, keep = self._masks(logits, slots)
        drawn = self.f_rec(phi)  # with the refine variant, each slot's map alone through f_rec: the slots' pictures
        if self.cfg.in_use_tau > 0 and not self.training:  # --slots auto: a slot that changes nothing is off
            use = in_use_rule(masks, drawn[:, :, :3], self.cfg.in_use_tau, self.cfg.in_use_area).float()
            cue = self._cue(robot)
            use = use if cue is None else cue.in_view(use, robot)
            masks, keep = kept_masks(masks, use), {"keep": use}
        recon = self._render(phi, masks, drawn)
        out = {"masks": masks, "rgb": drawn[:, :, :3], "recon": recon[:, :3], "phi": phi, **keep}
        return {**out, "depth": recon[:, 3:]} if self.cfg.depth_target else out

    def _masks(self, logits: torch.Tensor, slots: torch.Tensor) -> tuple[torch.Tensor, dict]:
        """The composing masks M^i from f_dec's logits; with cfg.adaptive only over the slots f_keep keeps, and
        {"keep": (B, K) weights, "keep_logit": (B, K)} beside them."""
        masks = slot_masks(logits)
        if self.f_keep is None:
            return masks, {}
        keep, logit = self.f_keep(slots)
        return kept_masks(masks, keep), {"keep": keep, "keep_logit": logit}

    def in_use(self, slots: torch.Tensor) -> torch.Tensor:
        """(B, K) bool: the slots in use: f_keep's decision (--slots gate), in_use_rule's (--slots auto), else every
        slot."""
        if self.f_keep is not None:
            return self.f_keep.logit(slots) > 0
        if self.cfg.in_use_tau > 0:
            return self.decode(slots)["keep"] > 0.5
        return torch.ones(slots.shape[:2], dtype=torch.bool, device=slots.device)

    def _render(self, phi: torch.Tensor, masks: torch.Tensor, rgb: torch.Tensor | None = None) -> torch.Tensor:
        """I_hat from maps Phi^i and composing masks M^i: sum_i M^i R^i with R^i = f_rec(Phi^i) (given or computed),
        or (refine) f_rec(sum_i M^i Phi^i)."""
        if self.cfg.transport_variant == "refine":
            return self.f_rec((masks * phi).sum(dim=1, keepdim=True))[:, 0]
        return compose(self.f_rec(phi) if rgb is None else rgb, masks)

    def forward(self, img: torch.Tensor, tgt: torch.Tensor | None = None, mix: float = 1.0,
                robot: torch.Tensor | None = None, depth: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """One image (B, 3, H, W) in [0, 1]: its slots and own reconstruction (inference). With tgt: `pair`.
        robot, depth: the robot's silhouettes and the depths (B, H, W) of img ((2B, H, W), src's then tgt's, with
        tgt)."""
        if tgt is not None:
            return self.pair(img, tgt, mix, robot, depth)
        z = self.slots(img, robot, depth)
        return {**self.decode(z, robot), "slots": z}

    def pair(self, src: torch.Tensor, tgt: torch.Tensor, mix: float = 1.0,
             robot: torch.Tensor | None = None, depth: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Both images of a pair (B, 3, H, W) encoded in one batch; each reconstructed from the other's transported
        features (or from its own slots when cfg.transport is off). mix in [0, 1] fades the transport in:
        Phi = Phi_own + mix (Phi_transported - Phi_own), and with source-masks the composing masks alike.
        Returns recon_s, recon_t and the masks (with cfg.depth_target also depth_s, depth_t (B, 1, H, W))."""
        b = src.shape[0]
        z = self.slots(torch.cat([src, tgt]), robot, depth)
        phi, logits = self.alpha(z, robot)
        masks, keep = self._masks(logits, z)
        comp = masks  # the masks each image's reconstruction is composed with
        if self.cfg.transport and mix > 0:
            phi_s, phi_t, m_s, m_t = phi[:b], phi[b:], masks[:b], masks[b:]
            mix = min(mix, 1.0)
            phi = torch.cat([transport(phi_t, m_t, phi_s, m_s, mix), transport(phi_s, m_s, phi_t, m_t, mix)])
            if self.cfg.transport_variant == "source-masks":  # I_hat_T = sum_i M_S^i f_rec(Phi_{T<-S}^i), faded in
                comp = masks + mix * (torch.cat([m_t, m_s]) - masks)
        recon = self._render(phi, comp)
        out = {"recon_s": recon[:b, :3], "recon_t": recon[b:, :3], "masks": masks, "slots": z, **keep}
        return {**out, "depth_s": recon[:b, 3:], "depth_t": recon[b:, 3:]} if self.cfg.depth_target else out
