"""The CoordConv encoder of the paper's appendix A.2."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

__all__ = ["CoordConvEncoder", "COORDINATES", "CPU_CHUNK_BYTES", "INITS", "coordinate_channels"]

#: What the two coordinate channels hold (``coordinates=``): the pixel's position in the image
#: (CoordConv, the paper), or its offset from the agent's pixel.
COORDINATES = ("absolute", "agent_relative")


#: Fresh-weight schemes of :class:`CoordConvEncoder` (``init=``).
INITS = ("kaiming", "torch")

#: ``cpu_chunk="auto"``: on a CPU, a batch goes through the convolutions in chunks whose widest
#: fp32 activation takes about this many bytes, so that a chunk's activations stay in the
#: cache (benchmarks/bench_encoder_chunks.py: the best chunk of each of this project's encoder
#: shapes lies at 4-16 MiB on AMD EPYC).
CPU_CHUNK_BYTES = 8 * 2**20


def coordinate_channels(height: int, width: int, device=None, dtype=torch.float32) -> torch.Tensor:
    """The two CoordConv channels (row and column coordinates in [-1, 1]): ``[2, H, W]``."""
    rows = torch.linspace(-1.0, 1.0, height, device=device, dtype=dtype)
    cols = torch.linspace(-1.0, 1.0, width, device=device, dtype=dtype)
    rr, cc = torch.meshgrid(rows, cols, indexing="ij")
    return torch.stack((rr, cc))


class CoordConvEncoder(nn.Module):
    """CoordConv image encoder: ``observation [B, C, H, W] -> latent [B, latent_dim]``.

    Two pixel-coordinate channels are concatenated to the input (CoordConv), then
    ``len(kernel_sizes)`` convolutions with ReLU ("same" padding), optional max-pooling after
    some of them, and a global max-pool, so the latent is the last convolution's channels.
    The defaults are the paper's Nav2D encoder (6 layers, latent 128) laid out like the
    authors' released code (three 1x1 convs of 64, then 3x3 convs with 2x2 pools), whose last
    layer had 96 channels.

    Args:
        observation_shape: ``(C, H, W)``, from the env's observation spec.

    Keyword Args:
        latent_dim: channels of the last convolution, i.e. the latent size (paper: 128).
        hidden_channels: channels of the other convolutions (``len(kernel_sizes) - 1`` values).
        kernel_sizes: one kernel size per convolution.
        pool_after: max-pool size after each convolution (1 = none); a global max-pool
            always follows the last one.
        channels_last: run the convolutions in channels-last memory format (about 2x faster
            on this project's CPUs under bf16 autocast, and what cuDNN prefers too).
        coordinates: ``"absolute"`` (CoordConv, the paper) or ``"agent_relative"``: the two
            channels hold each pixel's offset from the agent (row and column, in units of the
            image size, so in [-1, 1]), the agent being the brightest pixel of channel
            ``agent_channel``. The first 1x1 layers can then weigh an obstacle by its distance
            from the agent, which the absolute coordinates do not tell them (deviation from
            the paper, for Nav2D; same cost).
        agent_channel: the input channel that marks the agent (Nav2D: 1).
        agent_gain: part of the fresh weights: the first convolution's weights on
            ``agent_channel`` are multiplied by it after ``init`` (1: ``init`` alone, the
            paper). With absolute coordinates a fresh encoder's max-pooled features mostly peak
            where the coordinate weights do, not at the agent, so the move between two states
            is barely readable from them and the inverse model sits at chance for hundreds of
            steps; a gain of ~10 makes the agent's pixel stand out in the first layer's
            responses, and a linear readout of a fresh encoder's z' - z then tells the move
            (Nav2D 10 x 10: ~0.7 against ~0.4; docs/pretraining.md, "psi's plateau"). The architecture and the
            saved config are unchanged.
        init: the fresh weights. ``"kaiming"`` (default): He-normal weights for ReLU stacks
            (fan-in) and zero biases, so the activations keep their scale through the layers
            (a fresh Nav2D encoder's latents vary over states with a median std of ~0.12).
            ``"torch"``: PyTorch's default layer init, which shrinks the signal ~2.4x per
            layer: fresh latents vary with std ~5e-4 and ~30 % of them are constant (this
            project's earlier default; its psi sat at chance for ~1,100 steps).

    Attributes:
        cpu_chunk: how many states go through the convolutions at once on a CPU; a larger batch
            is split into chunks of this size and the latents concatenated (the same numbers up
            to float rounding: every layer works per state). One pass over a large batch spills
            its activations out of the cache: on AMD EPYC (2 threads, fp32), a no-grad pass over
            the 960 states of a fidelity phi step on 20 x 20 Nav2D runs ~2x faster in chunks
            (benchmarks/bench_encoder_chunks.py). Set it to ``"auto"`` (what a new encoder has):
            chunks of about :data:`CPU_CHUNK_BYTES` of widest activation (Nav2D 20 x 20: 54
            states, point mass 64 x 64: 16); an int: that many; ``None``: one pass. Not used on
            other devices, not saved with the weights.

    Examples:
        >>> enc = CoordConvEncoder((3, 20, 20))
        >>> enc(torch.zeros(8, 3, 20, 20)).shape
        torch.Size([8, 128])
        >>> enc.cpu_chunk
        54
    """

    def __init__(
        self,
        observation_shape: Sequence[int],
        *,
        latent_dim: int = 128,
        hidden_channels: Sequence[int] = (64, 64, 64, 96, 96),
        kernel_sizes: Sequence[int] = (1, 1, 1, 3, 3, 3),
        pool_after: Sequence[int] = (1, 1, 1, 2, 2, 1),
        channels_last: bool = True,
        coordinates: str = "absolute",
        agent_channel: int = 1,
        init: str = "kaiming",
        agent_gain: float = 1.0,
    ):
        super().__init__()
        if init not in INITS:
            raise ValueError(f"init must be one of {list(INITS)}, got {init!r}.")
        if coordinates not in COORDINATES:
            raise ValueError(f"coordinates must be one of {list(COORDINATES)}, got {coordinates!r}.")
        if not (isinstance(agent_gain, int | float) and not isinstance(agent_gain, bool) and agent_gain > 0):
            raise ValueError(f"agent_gain must be a number > 0 (1: the plain init), got {agent_gain!r}.")
        if len(observation_shape) != 3:
            raise ValueError(f"observation_shape must be (C, H, W), got {tuple(observation_shape)}.")
        if not (len(kernel_sizes) == len(pool_after) == len(hidden_channels) + 1):
            raise ValueError(
                "kernel_sizes and pool_after need one entry per convolution and hidden_channels "
                f"one fewer; got {len(kernel_sizes)}, {len(pool_after)} and {len(hidden_channels)}."
            )
        channels, height, width = (int(v) for v in observation_shape)
        self._config = {
            "observation_shape": [channels, height, width],
            "latent_dim": int(latent_dim),
            "hidden_channels": [int(c) for c in hidden_channels],
            "kernel_sizes": [int(k) for k in kernel_sizes],
            "pool_after": [int(p) for p in pool_after],
            "channels_last": bool(channels_last),
        }
        if coordinates != "absolute":  # (absolute: encoders saved before the option rebuild unchanged)
            self._config.update(coordinates=coordinates, agent_channel=int(agent_channel))
        if not 0 <= int(agent_channel) < channels:
            raise ValueError(f"agent_channel must index one of the {channels} input channels, got {agent_channel}.")
        self.coordinates = coordinates
        self.agent_channel = int(agent_channel)
        self.observation_shape = (channels, height, width)
        self.latent_dim = int(latent_dim)
        self.register_buffer("coords", coordinate_channels(height, width), persistent=False)
        layers: list[nn.Module] = []
        in_ch, (h, w) = channels + 2, (height, width)
        widest = in_ch * h * w  # the largest activation of one state, in elements (for cpu_chunk)
        for out_ch, kernel, pool in zip((*hidden_channels, latent_dim), kernel_sizes, pool_after):
            layers += [nn.Conv2d(in_ch, out_ch, kernel, padding="same"), nn.ReLU()]
            widest = max(widest, out_ch * h * w)
            if pool > 1:
                layers.append(nn.MaxPool2d(pool, ceil_mode=True))
                h, w = -(-h // pool), -(-w // pool)
            in_ch = out_ch
        self._widest = widest
        self.cpu_chunk = "auto"
        layers += [nn.AdaptiveMaxPool2d(1), nn.Flatten()]
        self.net = nn.Sequential(*layers)
        if init == "kaiming":
            for layer in self.net:
                if isinstance(layer, nn.Conv2d):
                    nn.init.kaiming_normal_(layer.weight, mode="fan_in", nonlinearity="relu")
                    nn.init.zeros_(layer.bias)
        if agent_gain != 1.0:
            with torch.no_grad():
                self.net[0].weight[:, self.agent_channel] *= float(agent_gain)
        self.channels_last = bool(channels_last)
        if self.channels_last:
            self.net.to(memory_format=torch.channels_last)

    @property
    def cpu_chunk(self) -> int | None:
        """States per chunk of a CPU pass (``None``: one pass); see the class docstring."""
        return getattr(self, "_cpu_chunk", None)  # (None for a module pickled before the attribute)

    @cpu_chunk.setter
    def cpu_chunk(self, value: int | str | None) -> None:
        if value == "auto":
            value = max(1, CPU_CHUNK_BYTES // (4 * self._widest))
        elif not (value is None or (isinstance(value, int) and not isinstance(value, bool) and value > 0)):
            raise ValueError(f"cpu_chunk must be 'auto', a number of states > 0 or None (one pass), got {value!r}.")
        self._cpu_chunk = value

    @property
    def config(self) -> dict:
        """Constructor arguments that rebuild this encoder (saved with trained weights)."""
        return dict(self._config)

    @torch.no_grad()
    def scale_output_(self, factor: float) -> None:
        """Multiply the latent by ``factor > 0`` exactly, in place: the last convolution's
        weight and bias are scaled (ReLU and max-pooling commute with a positive scale), so
        distances between latents keep their ratios."""
        if not factor > 0:
            raise ValueError(f"the scale factor must be > 0, got {factor}.")
        last = [m for m in self.net if isinstance(m, nn.Conv2d)][-1]
        last.weight.mul_(factor)
        last.bias.mul_(factor)

    @torch.no_grad()
    def init_from_data_(
        self,
        observation: torch.Tensor,
        *,
        target_std: float = 1.0,
        max_redraws: int = 32,
        min_active: float = 0.25,
        chunk: int = 256,
    ) -> dict:
        """Make this encoder's latent healthy on ``observation`` (a batch of states of the env it
        will see), in place: a data-dependent init in the spirit of LSUV (Mishkin & Matas, 2016),
        applied to the last convolution only.

        1. Every latent dim that is constant over the states, or moves on fewer than
           ``min_active`` of them (off its median value by more than ``1e-6`` of the median
           dim's std; such a dim is constant on most other states), gets fresh He-normal
           weights for its output channel (the last convolution's row and a zero bias), up to
           ``max_redraws`` times.
        2. Each dim is then scaled so that its std over the states is ``target_std``: the last
           convolution's row and bias are multiplied by ``target_std / std`` (ReLU and the
           max-pools commute with a positive per-channel scale, so this is exact).

        The other layers keep their weights. Returns ``{"redrawn": dims that needed fresh
        weights, "constant": dims still constant after all redraws (left unscaled), "dead": dims
        still moving on fewer than ``min_active`` of the states, "scale":
        (min, max) factor applied}``.

        Examples:
            >>> enc = CoordConvEncoder((3, 10, 10), latent_dim=16, hidden_channels=(8, 8, 8, 8, 8))
            >>> obs = torch.rand(64, 3, 10, 10)
            >>> info = enc.init_from_data_(obs)
            >>> torch.allclose(enc(obs).std(0), torch.ones(16), atol=1e-3)
            True
        """
        if not target_std > 0:
            raise ValueError(f"target_std must be > 0, got {target_std}.")
        if observation.shape[0] < 2:
            raise ValueError("init_from_data_ needs a batch of at least 2 states to measure the spread over states.")
        last = [m for m in self.net if isinstance(m, nn.Conv2d)][-1]

        def measure() -> tuple[torch.Tensor, torch.Tensor]:
            z = torch.cat([self(observation[i : i + chunk]).float() for i in range(0, len(observation), chunk)])
            z = z.double()
            std = z.std(0)
            # A dim that moves on only a few states is as good as constant on other states: it
            # counts as dead while fewer than min_active of the states leave its median value.
            moved = (z - z.median(0).values).abs() > 1e-6 * float(std.median().clamp_min(1e-30))
            dead = (moved.double().mean(0) < min_active) | (std == 0)
            return std, dead

        std, dead = measure()
        redrawn: set[int] = set()
        for _ in range(max_redraws):
            if not bool(dead.any()):
                break
            rows = dead.nonzero().flatten()
            redrawn.update(rows.tolist())
            fresh = torch.empty_like(last.weight[rows])
            nn.init.kaiming_normal_(fresh, mode="fan_in", nonlinearity="relu")
            last.weight[rows] = fresh
            last.bias[rows] = 0.0
            std, dead = measure()
        constant = std == 0
        factor = torch.where(constant, torch.ones_like(std), target_std / std.clamp_min(1e-30))
        last.weight.mul_(factor.to(last.weight.dtype).view(-1, 1, 1, 1))
        last.bias.mul_(factor.to(last.bias.dtype))
        live = factor[~constant]
        scale = (float(live.min()), float(live.max())) if live.numel() else (1.0, 1.0)
        return {
            "redrawn": sorted(redrawn),
            "constant": constant.nonzero().flatten().tolist(),
            "dead": dead.nonzero().flatten().tolist(),
            "scale": scale,
        }

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        if tuple(observation.shape[-3:]) != self.observation_shape:
            raise ValueError(
                f"the encoder was built for observations of shape {self.observation_shape}, got "
                f"{tuple(observation.shape[-3:])}: rebuild it from this env's observation spec."
            )
        batch = observation.shape[:-3]
        if observation.dtype == torch.uint8:  # the point mass's RGB frames: scale to [0, 1]
            observation = observation.float() / 255.0
        elif observation.dtype not in (torch.float32, torch.bfloat16, torch.float16):
            raise TypeError(
                f"the encoder takes float32 observations (or uint8 RGB frames), got {observation.dtype}: "
                "convert them with .float()."
            )
        x = observation.reshape(-1, *self.observation_shape)
        coords = self.coords.to(x.dtype).expand(x.shape[0], -1, -1, -1)
        if self.coordinates == "agent_relative":
            _, height, width = self.observation_shape
            where = x[:, self.agent_channel].flatten(1).argmax(-1)
            agent = torch.stack((where // width, where % width), -1).to(coords.dtype)  # [N, 2] (row, col)
            half = torch.tensor([max(height - 1, 1), max(width - 1, 1)], dtype=coords.dtype, device=x.device) / 2
            # coords hold r / half - 1 (linspace over [-1, 1]): the offset from the agent, halved
            coords = (coords - (agent / half - 1.0).view(-1, 2, 1, 1)) / 2
        x = torch.cat((x, coords), 1)
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        chunk = self.cpu_chunk
        if chunk is not None and x.device.type == "cpu" and x.shape[0] > chunk:
            z = torch.cat([self.net(part) for part in x.split(chunk)])
        else:
            z = self.net(x)
        return z.reshape(*batch, self.latent_dim)
