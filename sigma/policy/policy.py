"""`SigmaPolicy`: the trained network as a decentralized planner's brain at run time.

One forward for all agents of a state, each agent's recurrent state kept between calls.
Checkpoints hold the weights and the full network config; they load with
`torch.load(weights_only=True)` and a file that is corrupt or does not match is refused.
"""

from __future__ import annotations

import copy
import hashlib
import zipfile
import zlib
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from sigma.device import resolve_device

from .authors import AUTHORS_FORMAT, looks_like_authors, network_from_authors
from .config import NetworkConfig, Variant, preset
from .network import SigmaNetwork
from .packed import PackedEncoder

CHECKPOINT_FORMAT = "sigma-policy/1"
SHIPPED_CHECKPOINT = Path(__file__).resolve().parent / "weights" / "sigma.pt"
Precision = Literal["auto", "float32", "bfloat16"]
PRECISIONS = ("auto", "float32", "bfloat16")
ENCODER_ROWS = 256
"""Observations per encoder call: the encoder is arithmetic-bound from about a hundred images a
call, and per image it got slower past about a thousand (its activations outgrow the cache)."""
TIE_MARGIN = 0.05
"""A bfloat16 policy's agents whose best two Q-values are closer than this are re-checked in
float32 (`SigmaPolicy.decide`): bfloat16 stalks moved the shipped policy's Q-values by at most
0.064 over 40544 agent-steps, and every decision that differed had a gap under 0.015."""


def shipped_checkpoint(variant: str = "sigma") -> Path:
    """Where the package ships the trained checkpoint of a variant (`weights/<variant>.pt`)."""
    return SHIPPED_CHECKPOINT.parent / f"{variant}.pt"


def file_sha256(path: str | Path) -> str:
    """The file's SHA-256 (hex): what logs and results record of the checkpoint they used."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def auto_precision() -> str:
    """'bfloat16' where this CPU runs bfloat16 convolutions natively (AMX tiles or AVX-512
    BF16, with oneDNN in this PyTorch), 'float32' elsewhere (bfloat16 emulated in float32
    arithmetic is slower than float32 itself). bfloat16 counts as the same decisions: its
    greedy actions equal float32's on at least 99.9 % of a recorded set of agent-steps
    (tests/policy/test_precision.py; BENCHMARKS.md)."""
    cpu = getattr(torch, "cpu", None)
    native = False
    for probe in ("_is_amx_tile_supported", "_is_avx512_bf16_supported"):
        try:
            native = native or bool(getattr(cpu, probe)())
        except (AttributeError, RuntimeError):
            continue
    return "bfloat16" if native and torch.backends.mkldnn.is_available() else "float32"


def resolve_precision(precision: str) -> str:
    """'auto' -> what `auto_precision` picks here; 'float32' / 'bfloat16' as they are."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    return auto_precision() if precision == "auto" else precision


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; the message names the file and the reason."""


def save_checkpoint(path: str | Path, network: SigmaNetwork, meta: dict | None = None) -> None:
    torch.save({"format": CHECKPOINT_FORMAT, "network": network.config.to_dict(),
                "state_dict": network.state_dict(), "meta": dict(meta or {})}, path)


def load_checkpoint(path: str | Path) -> tuple[SigmaNetwork, dict]:
    """(network, meta) from a checkpoint file, or CheckpointError: the project's format, or
    the SIGMA authors' published state_dicts (`sigma.policy.authors`; meta["source"] then
    says so)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint")
    damaged = _damaged_member(path)
    if damaged:
        raise CheckpointError(f"{path}: not a readable checkpoint (damaged: {damaged})")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - weights_only loading runs no code; any failure
        # is a damaged or foreign file
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(exc).__name__}: "
                              f"{str(exc).splitlines()[0] if str(exc) else ''})") from None
    if looks_like_authors(data):  # the SIGMA authors' published format: a bare state_dict
        try:
            network = network_from_authors(data, str(path))
        except ValueError as exc:
            raise CheckpointError(str(exc)) from None
        meta = {"source": AUTHORS_FORMAT}
    else:
        network, meta = _from_project_format(path, data)
    bad = [name for name, t in network.state_dict().items()
           if t.is_floating_point() and not bool(torch.isfinite(t).all())]
    if bad:
        raise CheckpointError(f"{path}: weights are not finite (NaN or inf in {bad[0]}"
                              + (f" and {len(bad) - 1} more" if len(bad) > 1 else "") + ")")
    network.eval()
    return network, meta


def _damaged_member(path: Path) -> str:
    """'' for an intact file; else what is wrong. torch's checkpoints are zip archives, and
    torch.load does not check their CRC-32s: a file damaged inside a tensor's bytes would load
    as other weights. Every member is read and checked here (a checkpoint is a few MB)."""
    try:
        if not zipfile.is_zipfile(path):
            return ""  # torch's legacy format: torch.load judges it
        with zipfile.ZipFile(path) as archive:
            bad = archive.testzip()
    except (OSError, zipfile.BadZipFile, EOFError, zlib.error, ValueError) as exc:
        return f"{type(exc).__name__}: {exc}"
    return f"CRC-32 mismatch in {bad}" if bad else ""


def _from_project_format(path: Path, data: object) -> tuple[SigmaNetwork, dict]:
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
        found = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise CheckpointError(f"{path}: not a SIGMA policy checkpoint (format {found!r}, "
                              f"expected {CHECKPOINT_FORMAT!r}) nor a state_dict of the SIGMA "
                              f"authors' network")
    try:
        config = NetworkConfig.from_dict(data["network"], where="network config")
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: {exc}") from None
    network = SigmaNetwork(config)
    try:
        network.load_state_dict(data["state_dict"], strict=True)
    except (KeyError, RuntimeError) as exc:
        first = str(exc).splitlines()
        raise CheckpointError(f"{path}: weights do not match the config it carries "
                              f"({' '.join(first[:2])})") from None
    return network, dict(data.get("meta", {}))


class SigmaPolicy:
    """Decentralized policy over a `GridEnv`'s observations: `act(obs, pos) -> actions`.

    `precision="bfloat16"` runs the convolutional encoder in bfloat16 (fast on CPUs with AMX
    or AVX-512 BF16); decisions can then differ from float32 where Q-values nearly tie.
    `"auto"` (the default of `load`) picks bfloat16 where the CPU has either, float32
    elsewhere; `precision` holds what was picked.
    The encoder runs with pre-packed oneDNN weights (`packed.PackedEncoder`; in float32 the
    same stalks as the eager encoder) where this PyTorch has oneDNN; `packed=False`, or a build
    without it, runs the eager encoder. Each step encodes only the observations that changed
    since the step before (`encode`); `skip_unchanged=False` encodes all of them every step.
    """

    def __init__(self, network: SigmaNetwork, precision: Precision = "float32",
                 meta: dict | None = None, packed: bool = True,
                 skip_unchanged: bool = True, device: str | torch.device = "cpu") -> None:
        self.device = resolve_device(device)
        """Where the network runs (`sigma.device`); observations in and actions out
        stay numpy on the CPU."""
        self.network = network.to(self.device).eval()
        self.config = network.config
        # 'auto' weighs this CPU's bfloat16 support; on a GPU the policy decides in float32.
        self.precision = "float32" if precision == "auto" and self.device.type != "cpu" \
            else resolve_precision(precision)
        self.meta = dict(meta or {})
        self.hidden: torch.Tensor | None = None
        self.last_q: np.ndarray | None = None
        self._previous: tuple[torch.Tensor, torch.Tensor] | None = None  # last obs, stalks
        self.packed = packed and self.device.type == "cpu"  # oneDNN: CPU only
        self.skip_unchanged = skip_unchanged
        self._encoder: PackedEncoder | torch.nn.Module | None = None
        self._encoder_f32: PackedEncoder | torch.nn.Module | None = None
        self.tie_margin = TIE_MARGIN if self.precision == "bfloat16" else 0.0
        self.rechecked = 0
        """Agent-decisions a bfloat16 policy re-checked in float32 (since construction)."""

    @classmethod
    def from_preset(cls, name: str = "paper", variant: Variant = "sigma", seed: int = 0,
                    precision: Precision = "float32",
                    device: str | torch.device = "cpu") -> SigmaPolicy:
        """Random weights of a preset size (`paper`, `small`): for tests and benchmarks."""
        torch.manual_seed(seed)
        return cls(SigmaNetwork(preset(name, variant)), precision, device=device)

    @classmethod
    def load(cls, path: str | Path | None = None, precision: Precision = "auto",
             device: str | torch.device = "cpu") -> SigmaPolicy:
        """A checkpoint (the project's or the SIGMA authors' format); with no path, the trained
        policy shipped with the package. Decisions in bfloat16 where this CPU runs it natively
        (`auto_precision`), else in float32; on `device` (`resolve_device`: auto, cpu, cuda,
        cuda:N)."""
        if path is None:
            path = SHIPPED_CHECKPOINT
            if not path.is_file():
                raise CheckpointError(f"no shipped checkpoint at {path}: none has been trained "
                                      f"into the package yet; pass a checkpoint path")
        device = resolve_device(device)  # a GPU asked for and absent: before loading
        network, meta = load_checkpoint(path)
        return cls(network, precision, meta, device=device)

    def env_options(self) -> dict:
        """The `GridEnv` keyword arguments whose observations this policy reads."""
        return self.config.env_options()

    def save(self, path: str | Path) -> None:
        save_checkpoint(path, self.network, self.meta)

    def weights_changed(self) -> None:
        """Call after loading new weights into `network` (drops the encoder's packed copy and
        the last step's stalks)."""
        self._encoder = None
        self._encoder_f32 = None
        self._previous = None

    def _inference_encoder(self) -> PackedEncoder | torch.nn.Module:
        if self._encoder is None:
            dtype = torch.bfloat16 if self.precision == "bfloat16" else torch.float32
            encoder = self.network.encoder
            packed = (PackedEncoder.build(encoder, dtype, self.config.fov) if self.packed
                      else None)
            if packed is not None:
                self._encoder = packed
            elif dtype == torch.float32:
                self._encoder = encoder
            else:  # a bfloat16, channels-last copy: what oneDNN's bfloat16 kernels want
                self._encoder = copy.deepcopy(encoder).to(torch.bfloat16).to(
                    memory_format=torch.channels_last)
        return self._encoder

    def encode(self, obs: torch.Tensor,
               previous: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
        """(B, n, C, k, k) observations -> (B, n, stalk_dim) float32 stalks, in this policy's
        precision: the encoder part of `act`, for callers that batch episodes themselves.

        `previous` = (observations, stalks) of the step before, of the same shapes (NaN
        observation rows: agents that have none): only the observations that changed are
        encoded, the others keep their stalks. The encoder works image by image, so the stalks
        are the ones a full encode gives (bit for bit on oneDNN, where checked); late in an
        episode most agents wait, and most observations repeat.
        """
        b, n = obs.shape[:2]
        flat = obs.reshape(b * n, *obs.shape[2:])
        if previous is None:
            return self._encode_rows(flat).view(b, n, -1)
        prev_obs, prev_stalk = previous
        if prev_obs.shape != obs.shape or prev_stalk.shape[:2] != (b, n):
            raise ValueError(f"previous observations {tuple(prev_obs.shape)} / stalks "
                             f"{tuple(prev_stalk.shape)} do not match observations "
                             f"{tuple(obs.shape)}")
        changed = (flat != prev_obs.reshape(flat.shape)).flatten(1).any(1).nonzero()[:, 0]
        stalk = prev_stalk.reshape(b * n, -1).clone()
        if changed.numel():
            stalk[changed] = self._encode_rows(flat[changed])
        return stalk.view(b, n, -1)

    def _float32_encoder(self) -> PackedEncoder | torch.nn.Module:
        """The float32 encoder a bfloat16 policy re-checks near ties with."""
        if self._encoder_f32 is None:
            packed = (PackedEncoder.build(self.network.encoder, torch.float32, self.config.fov)
                      if self.packed else None)
            self._encoder_f32 = packed if packed is not None else self.network.encoder
        return self._encoder_f32

    def _encode_rows(self, images: torch.Tensor,
                     encoder: PackedEncoder | torch.nn.Module | None = None) -> torch.Tensor:
        """(M, C, k, k) -> (M, stalk_dim) float32, in calls of at most ENCODER_ROWS images."""
        encoder = encoder if encoder is not None else self._inference_encoder()
        parts = []
        for x in images.split(ENCODER_ROWS):
            if not isinstance(encoder, PackedEncoder):
                x = x.to(next(encoder.parameters()).dtype).contiguous(
                    memory_format=torch.channels_last)
            parts.append(encoder(x).to(torch.float32))
        return torch.cat(parts) if len(parts) > 1 else parts[0]

    def reset(self) -> None:
        """Forget every agent's memory (call at the start of an episode)."""
        self.hidden = None
        self.last_q = None
        self._previous = None

    @torch.inference_mode()
    def act(self, obs: np.ndarray, pos: np.ndarray) -> np.ndarray:
        """obs (n, C, 2r+1, 2r+1) and pos (n, 2) as `GridEnv.observe()` gives them (C = 6 plus
        the priority, stuck and claim channels this policy reads: see `env_options`) -> (n,)
        greedy actions (0 stay, 1 up, 2 down, 3 left, 4 right)."""
        k, c = self.config.fov, self.config.obs_channels
        if obs.ndim != 4 or obs.shape[1:] != (c, k, k):
            names = [name for name, on in (("priority", self.config.priority_channel),
                                           ("stuck", self.config.stuck_steps),
                                           ("claim", self.config.claim_channel)) if on]
            extra = f", with the {' and '.join(names)} channels" if names else ""
            raise ValueError(f"observations must be (n, {c}, {k}, {k}) for this policy (obs "
                             f"radius {self.config.obs_radius}{extra}), got {obs.shape}")
        if pos.shape != (obs.shape[0], 2):
            raise ValueError(f"positions must be ({obs.shape[0]}, 2), got {pos.shape}")
        if self.hidden is not None and self.hidden.shape[1] != obs.shape[0]:
            raise ValueError(f"policy holds memory for {self.hidden.shape[1]} agents, got "
                             f"{obs.shape[0]}; call reset() between episodes")
        # A copy: GridEnv reuses its observation buffers, and the next call compares with it.
        obs_t = torch.tensor(obs, dtype=torch.float32, device=self.device)[None]
        pos_t = torch.from_numpy(np.ascontiguousarray(pos)).to(self.device, torch.int64)[None]
        q, self.hidden, stalk = self.decide(obs_t, pos_t, self.hidden, self._previous)
        if self.skip_unchanged:
            self._previous = (obs_t, stalk)
        q = q[0].cpu()
        self.last_q = q.numpy()
        return q.argmax(-1).numpy()

    def decide(self, obs: torch.Tensor, pos: torch.Tensor, hidden: torch.Tensor | None,
               previous: tuple[torch.Tensor, torch.Tensor] | None = None
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One decision step for (B, n, ...) float observations and positions: (Q-values
        (B, n, 5), the next recurrent state, the stalks used), on the policy's device (inputs
        elsewhere are moved there). `previous`: as for `encode`.

        In bfloat16, the stalks move Q-values by up to a few hundredths: where an agent's best
        two actions are closer than `tie_margin`, its stalk is encoded again in float32 and the
        step rerun, so that near ties are decided as float32 decides them."""
        device = self.device
        obs, pos = obs.to(device), pos.to(device)
        hidden = None if hidden is None else hidden.to(device)
        if previous is not None:
            previous = (previous[0].to(device), previous[1].to(device))
        stalk = self.encode(obs, previous)
        q, new_hidden, _, _ = self.network.step(obs, pos, hidden, stalk=stalk)
        if self.tie_margin > 0:
            top = q.topk(2, dim=-1).values
            close = (top[..., 0] - top[..., 1]) < self.tie_margin
            if close.any():
                stalk = stalk.clone()
                stalk[close] = self._encode_rows(obs[close], self._float32_encoder())
                q, new_hidden, _, _ = self.network.step(obs, pos, hidden, stalk=stalk)
                self.rechecked += int(close.sum())
        return q, new_hidden, stalk
