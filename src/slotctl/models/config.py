"""The models' shapes and their defaults, torch-free, so the command line reads them without loading torch."""

from __future__ import annotations

from dataclasses import asdict, dataclass


# I_hat_T from the transported maps Phi_{T<-S}^i: target-masks sum_i M_T^i f_rec(Phi^i) (the paper's, as read in
# issue 3); source-masks sum_i M_S^i f_rec(Phi^i); refine f_rec(sum_i M_T^i Phi^i), one f_rec over the composed map
TRANSPORT_VARIANTS = ("target-masks", "source-masks", "refine")
# a slot for the robot from its own silhouette r: off; gate, slot 0 may take only r's pixels (r needed wherever the
# model encodes); target, the slot nearest r learns it in training (a loss), so the model encodes from RGB alone
ROBOT_CUES = ("off", "gate", "target")


def cue_mode(value) -> str:
    """A stored robot_cue as a mode: checkpoints from before the modes hold True (the gate) or False (off)."""
    if isinstance(value, bool) or value is None:
        return "gate" if value else "off"
    return value


@dataclass(frozen=True)
class TransportConfig:
    """Shapes of SlotTransport. image_size must be a multiple of 2^dec_upsamples (f_dec's broadcast grid side)."""

    image_size: int = 64
    num_slots: int = 5
    slot_dim: int = 64
    enc_channels: int = 32
    dec_channels: int = 32
    feat_dim: int = 8  # m: channels of each slot's feature map Phi^i
    iters: int = 3
    transport: bool = True
    key_position: bool = False  # True: slot attention's keys see the position embedding too (the usual recipe)
    dec_upsamples: int = 2  # f_dec's 2x upsampling stages (0-3): its broadcast grid is image_size / 2^dec_upsamples
    slot_frames: bool = True  # each slot carries its position and spread, and f_dec draws it in that frame
    bilevel: bool = True  # gradients skip all but slot attention's last iteration, which passes them to the init
    dec_refine: bool = False  # f_dec ends in a 16-channel layer and a 3x3 conv at full resolution (2.7x its cost)
    rec_kernel: int = 1  # f_rec's first kernel: 1 per pixel, 3 with a 3x3 context
    sampled_init: bool = False  # slots drawn per image from one learned Gaussian (Locatello et al.); False: K vectors
    transport_variant: str = "target-masks"  # how I_hat_T is made from the transported maps (TRANSPORT_VARIANTS)
    robot_cue: str = "off"  # a slot for the robot from its silhouette (the episodes' robot_mask): ROBOT_CUES
    depth_target: bool = False  # f_rec draws each slot's depth too, a target beside RGB (SAVi++); input stays RGB
    depth_input: bool = False  # f_enc sees the depth (depth_target's units) as a fourth channel: RGB-D in
    adaptive: bool = False  # --slots gate: f_keep decides per frame which of the num_slots slots are in use
    in_use_tau: float = 0.0  # --slots auto: slot i in use where taking it out changes I_hat by > this MSE; 0: all
    in_use_area: float = 0.0  # --slots auto: also in use where front-most on > this share of the pixels; 0: not
    # --slots auto's recount at inference (models/recount.py), 0: off. A spare slot offered the worst blob of pixels
    # drawn with squared error > seed_error, kept where the MSE falls by > seed_gain; a slot left out of slot
    # attention, kept off where the MSE rises by < merge_gain
    seed_error: float = 0.0
    seed_gain: float = 0.0
    merge_gain: float = 0.0
    arm_slot: int = -1  # the slot the target cue trained to the silhouette, found at each save; -1: none found
    mask_sparsity: float = 0.0  # training: L + this mean_b sum_i sqrt(mean_x M^i) (--slots auto); 0: off

    # fields older checkpoints lack, with the value those checkpoints were trained with (not today's default)
    LEGACY = {"key_position": True, "dec_upsamples": 3, "slot_frames": False, "bilevel": False, "dec_refine": True,
              "rec_kernel": 3}

    def __post_init__(self):
        object.__setattr__(self, "robot_cue", cue_mode(self.robot_cue))

    def to_dict(self) -> dict:
        return asdict(self)

    @property
    def gated(self) -> bool:
        """Slot 0 gated by the silhouette: every encode needs one (training, evaluate; not goal images)."""
        return self.robot_cue == "gate"

    @property
    def cue_slot(self) -> int:
        """The slot an encode given the silhouette steers (RobotCue), -1 none: 0 with the gate; with --slots auto and
        the target cue, arm_slot, in use exactly where the silhouette is in view."""
        if self.gated:
            return 0
        return self.arm_slot if self.robot_cue == "target" and self.in_use_tau > 0 else -1

    @property
    def encode_needs(self) -> tuple[str, ...]:
        """What every encode needs beside the image (episodes.OPTIONAL): the silhouette for the gate, the depth for
        an RGB-D encoder."""
        return ("robot_mask",) * self.gated + ("depth",) * self.depth_input

    @property
    def out_channels(self) -> int:
        """Channels f_rec draws per slot: RGB, and the depth with depth_target."""
        return 3 + self.depth_target

    @property
    def z_dim(self) -> int:
        """Length of a slot vector z_i: slot_dim, plus [p_y, p_x, s_y, s_x] with slot_frames."""
        return self.slot_dim + 4 * self.slot_frames

    def validate(self) -> None:
        if self.dec_upsamples not in (0, 1, 2, 3):
            raise ValueError(f"--dec-upsamples must be 0, 1, 2 or 3, got {self.dec_upsamples}")
        if self.image_size % max(2, 2 ** self.dec_upsamples):
            raise ValueError(f"image size {self.image_size} must be a multiple of {max(2, 2 ** self.dec_upsamples)} "
                             f"for --dec-upsamples {self.dec_upsamples}")
        if self.rec_kernel not in (1, 3):
            raise ValueError(f"f_rec's kernel must be 1 or 3, got {self.rec_kernel}")
        if self.num_slots < 2:
            raise ValueError(f"--slots must be at least 2, got {self.num_slots}")
        if self.arm_slot >= self.num_slots:
            raise ValueError(f"arm_slot {self.arm_slot} is not one of the {self.num_slots} slots")
        if self.robot_cue not in ROBOT_CUES:
            raise ValueError(f"--robot-cue must be one of {', '.join(ROBOT_CUES)}, got {self.robot_cue!r}")
        if self.transport_variant not in TRANSPORT_VARIANTS:
            raise ValueError(f"--transport-variant must be one of {', '.join(TRANSPORT_VARIANTS)}, "
                             f"got {self.transport_variant!r}")
        if self.transport_variant != "target-masks" and not self.transport:
            raise ValueError(f"--transport-variant {self.transport_variant} needs the transport (drop --no-transport)")
        if self.sampled_init and self.transport:
            raise ValueError("sampled initial slots come in a new order each time, so slot i of one frame is not slot "
                             "i of the next: the transport needs learned initial slots")


# a dynamics checkpoint's model key -> its name in tables
MODEL_NAMES = {"gnn": "SlotGNN", "mlp": "SlotMLP", "forwgnn": "ForwGNN", "kinet": "KINet"}
BASELINES = ("forwgnn", "kinet")  # Table II's dynamics models that train from the images, with no SlotTransport


@dataclass(frozen=True)
class DynamicsConfig:
    """Shapes of a dynamics model over K slots of size d and a 4-number push a_t."""

    num_slots: int
    slot_dim: int
    model: str = "gnn"  # gnn | mlp
    hidden: int = 128  # edge embedding and MLP width
    rounds: int = 1  # message-passing rounds (gnn)
    action_dim: int = 4
    action_frame: bool = False  # gnn: each node also gets the push relative to its slot's centre p (z[-4:-2])
    push_frame: bool = False  # gnn (with action_frame): that relative push, and the predicted move of p, in the push's axes
    gate: bool = False  # gnn: z^{t+1} = z^t + g Delta z, a gate g in (0, 1) per slot for its appearance and its frame
    frame_dim: int = 0  # the entries at the end of z that are its frame [p, s] (4 for slots with frames), gated apart
    substeps: int = 1  # gnn: a push applied as this many equal sub-pushes along its segment, one graph step each

    def to_dict(self) -> dict:
        return asdict(self)

    def validate(self) -> None:
        if self.model not in ("gnn", "mlp"):
            raise ValueError(f"a slot dynamics model is gnn or mlp, got {self.model!r}")
        if self.rounds < 1:
            raise ValueError(f"--rounds must be at least 1, got {self.rounds}")
        if self.action_frame and self.model != "gnn":
            raise ValueError("--action-frame is for --model gnn (SlotMLP sees every slot at once)")
        if self.push_frame and not self.action_frame:
            raise ValueError("--push-frame needs --action-frame (the push relative to each slot's centre)")
        if self.gate and self.model != "gnn":
            raise ValueError("--gate is for --model gnn (SlotMLP has no per-slot update to gate)")
        if self.substeps < 1 or (self.substeps > 1 and self.model != "gnn"):
            raise ValueError(f"--substeps must be at least 1, and above 1 only with --model gnn; got {self.substeps}")


@dataclass(frozen=True)
class ForwGNNConfig:
    """ForwGNN (Ye et al. 2020): one node per ground-truth entity (background, robot, objects), z_i = [f_app(I, M_i),
    pose_i (7), p_i, s_i] with the frame [p, s] of its mask M_i; SlotGNN's graph over them; f_dec/f_rec render."""

    image_size: int
    num_slots: int  # the dataset's entities, in legend order: node i is entity i
    model: str = "forwgnn"
    app_dim: int = 32  # f_app's appearance vector per node
    hidden: int = 128
    rounds: int = 1
    enc_channels: int = 32
    dec_channels: int = 32
    feat_dim: int = 8

    def to_dict(self) -> dict:
        return asdict(self)

    @property
    def out_channels(self) -> int:
        """Channels f_rec draws per slot: RGB, and the depth with depth_target."""
        return 3 + self.depth_target

    @property
    def z_dim(self) -> int:
        return self.app_dim + 7 + 4  # appearance, pose (position x 3, quaternion x 4), frame [p, s]


@dataclass(frozen=True)
class KINetConfig:
    """KINet (Rezazadeh et al. 2023): K unsupervised keypoints z_k = [f_k, p_k, s] (the source features under its
    Gaussian, its position, the Gaussian's width), a graph network over them predicting each p_k's displacement,
    and the next image rendered by transporting the source features to the predicted keypoints."""

    image_size: int
    num_slots: int = 6  # K keypoints
    model: str = "kinet"
    feat_dim: int = 32  # channels of the feature map Phi (image_size / 4 on a side)
    channels: int = 32
    sigma: float = 0.1  # the keypoints' Gaussian std, in the (-1, 1) frame of the image
    hidden: int = 128
    rounds: int = 1

    def to_dict(self) -> dict:
        return asdict(self)

    @property
    def out_channels(self) -> int:
        """Channels f_rec draws per slot: RGB, and the depth with depth_target."""
        return 3 + self.depth_target

    @property
    def z_dim(self) -> int:
        return self.feat_dim + 4

    def validate(self) -> None:
        if self.num_slots < 2:
            raise ValueError(f"--keypoints must be at least 2, got {self.num_slots}")
        if self.image_size % 4:
            raise ValueError(f"KINet needs an image size that is a multiple of 4, got {self.image_size}")
