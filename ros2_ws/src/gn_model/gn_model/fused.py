"""A fused CPU kernel for the graph network's inference (planning), tiled over the batch.

:meth:`gn_model.networks.GraphNetwork.forward` without gradient, on float32 CPU tensors, hands the
batch to ``fused_kernel.cpp`` when the network's shape is one the kernel knows (one hidden layer
per f, no LayerNorm, one GNB2 step: ``gn_best``, ``gn_fast``, ``gn_decoders``); anything else, and
any machine where the kernel cannot be built, runs the torch path as before. Same function: the
tests compare both to 1e-5.

:meth:`gn_model.model.ForwardModel.predict_next` goes one step further on the same program
(:meth:`FusedProgram.step`): the kernel reads the raw state and writes the next state, with the
model's input transform (root-relative x / y, ``(x - mean) / std`` clamped) and output transform
(``state + delta_mean + delta_scale * raw``, quaternions rescaled) in the tile's own loops
(:func:`model_io`: the normaliser's statistics, cached like the weights).

Why a kernel: at the MPC's batch the torch path's per-edge activations are a few MB each and the
GN is bound by memory traffic (``docs/notes/issue-10.md``); the kernel takes a tile of graphs
through both blocks with every intermediate in a small per-thread buffer.

The math (the weights this module hands over). Every first layer is split by input columns, as in
:meth:`gn_model.networks.GNBlock.forward_pieces`; the last layer of every f_e / f_n (no activation
after it) is composed into the layers that consume its output, so block 1's hidden activations
``he1 [E, H]``, ``hn1 [N, H]`` are what block 2 and f_g read:

    he1_j = relu(x_s Ws + x_r Wr + p_j Wq + c1_j)               x: node features, p: (a, q, qdot)
    hn1_i = relu(x_i Wn + (sum_{j->i} he1_j) Wa' + cn1_i)        Wa' = Wa W_e,last
    hg1   = relu(sum_i hn1_i Wgn' + sum_j he1_j Wge' + bg')        f_g's hidden layer; its output g1 only
    he2_j = relu(hn1_s Vs' + x_s Vsx + hn1_r Vr' + x_r Vrx + he1_j Ve' + p_j Vq + hg1 Vg' + c2_j)   feeds
    hn2_i = relu(hn1_i Un' + x_i Ux + (sum_{j->i} he2_j) Ua' + hg1 Ug' + cn2_i)     block 2: Vg' = W_g,last Vg
    node delta_i = hn2_i Wh' + bh'_i;  joint delta_j = (he2_j + he2_{J+j}) Wj' + bj'

The constants c fold the biases, the one-hot node / joint ids and the edge directions. The
composition is done in float64 and rounded once.

The shared library is compiled on first use with the system's C++ compiler (``CXX``, else ``g++``,
``-O3 -march=native``) into ``$GN_FUSED_CACHE`` (default ``~/.cache/gn_adapt/fused``), keyed by the
source, the compiler and the CPU's flags. ``GN_FUSED=0`` turns the kernel off.
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import platform
import shutil
import subprocess
import tempfile
import threading
import weakref
from dataclasses import dataclass
from pathlib import Path

import torch

from gn_robot.layout import JOINT_FEATURES, NODE_FEATURES

LOG = logging.getLogger(__name__)
SOURCE = Path(__file__).with_name("fused_kernel.cpp")
ABI_VERSION = 2
TILE = 16
"""Graphs per tile: gn_best's scratch is then about 400 kB per thread (tiles of 8, 16 and 32 measured within
noise of each other at one thread, 8 slower at two)."""
_NODE_OUT, _JOINT_OUT = 16, 8  # the kernel's padded head widths

PROGRAMS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
"""network -> (parameter key, FusedProgram or None, its parameters, :func:`structure_generation` when they were
listed): outside the module, so that a deepcopy or pickle of the network never meets the ctypes pointers."""

IOS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
"""forward model -> (statistics key, FusedIo): its input / output transforms for :func:`FusedProgram.step`."""

_structure_generation = 0


def _count_structure_change(*_: object) -> None:
    global _structure_generation
    _structure_generation += 1


# Any parameter or submodule assigned anywhere bumps the generation: a cached program's key then needs no walk
# over the module tree per call (the walk alone cost 40 us per step, 24 parameters: a plan makes 15 steps).
torch.nn.modules.module.register_module_parameter_registration_hook(_count_structure_change)
torch.nn.modules.module.register_module_module_registration_hook(_count_structure_change)


def structure_generation() -> int:
    """Bumped whenever any module in the process is given a new parameter or submodule."""
    return _structure_generation


DISABLED: weakref.WeakSet = weakref.WeakSet()
"""Networks that always take the torch path (:meth:`gn_model.model.ForwardModel.set_fused_inference`)."""

_lock = threading.Lock()
_library: ctypes.CDLL | None = None
_load_error: str | None = None


def enabled(network: torch.nn.Module | None = None) -> bool:
    """False when ``GN_FUSED=0`` (read on every call, so a test or benchmark can switch it) or when
    ``network`` was switched off (:data:`DISABLED`)."""
    return os.environ.get("GN_FUSED", "1") != "0" and (network is None or network not in DISABLED)


def _cpu_signature() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("flags", "Features")):
                return line
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _cache_dir() -> Path:
    configured = os.environ.get("GN_FUSED_CACHE")
    return Path(configured) if configured else Path.home() / ".cache" / "gn_adapt" / "fused"


def _torch_uses_gnu_openmp() -> bool:
    """True when torch's CPU threads are GNU OpenMP's (libgomp.so.1, as in the PyPI wheels): the kernel is then
    built with -fopenmp and binds to that same runtime (one thread pool for torch and the kernel)."""
    return "parallel backend: OpenMP" in torch.__config__.parallel_info() and _loaded("libgomp")


def _loaded(name: str) -> bool:
    try:
        return name in Path("/proc/self/maps").read_text()
    except OSError:
        return False


def _compile(compiler: str, target: Path) -> None:
    flags = ["-O3", "-std=c++17", "-shared", "-fPIC", "-pthread"]
    threading_flags = [["-fopenmp"], []] if _torch_uses_gnu_openmp() else [[]]
    with tempfile.TemporaryDirectory(dir=target.parent) as work:
        built = Path(work) / target.name
        errors = []
        # -march=native: some compilers / CPUs refuse it; -fopenmp: a compiler without OpenMP
        for arch, threads in ((a, t) for t in threading_flags for a in (["-march=native"], [])):
            command = [compiler, *flags, *arch, *threads, str(SOURCE), "-o", str(built)]
            result = subprocess.run(command, capture_output=True, text=True, timeout=300, check=False)
            if result.returncode == 0:
                os.replace(built, target)  # atomic: a concurrent process sees the old name or the whole file
                return
            errors.append(f"{' '.join(command)}: {result.stderr.strip()[-2000:]}")
        raise RuntimeError("\n".join(errors))


def library() -> ctypes.CDLL | None:
    """The compiled kernel (built on first call), or None if it cannot be built here."""
    global _library, _load_error
    with _lock:
        if _library is not None or _load_error is not None:
            return _library
        try:
            compiler = os.environ.get("CXX") or shutil.which("g++") or shutil.which("c++")
            if not compiler:
                raise RuntimeError("no C++ compiler (set CXX or install g++)")
            version = subprocess.run([compiler, "--version"], capture_output=True, text=True, check=False).stdout
            key = hashlib.sha256(
                b"\0".join(
                    s.encode()
                    for s in (SOURCE.read_text(), compiler, version, _cpu_signature(), str(_torch_uses_gnu_openmp()))
                )
            ).hexdigest()[:16]
            cache = _cache_dir()
            cache.mkdir(parents=True, exist_ok=True)
            target = cache / f"gn_fused_{key}.so"
            if not target.exists():
                LOG.info("compiling the fused GN kernel into %s", target)
                _compile(compiler, target)
            loaded = ctypes.CDLL(str(target))
            if loaded.gn_fused_abi_version() != ABI_VERSION:
                raise RuntimeError(f"{target}: ABI version {loaded.gn_fused_abi_version()}, expected {ABI_VERSION}")
            loaded.gn_fused_forward.restype = ctypes.c_int
            loaded.gn_fused_forward.argtypes = [ctypes.c_void_p] * 6 + [ctypes.c_int64, ctypes.c_int64]
            loaded.gn_fused_step.restype = ctypes.c_int
            loaded.gn_fused_step.argtypes = [ctypes.c_void_p] * 8 + [ctypes.c_int64, ctypes.c_int64]
            _library = loaded
        except (OSError, RuntimeError, subprocess.SubprocessError) as error:
            _load_error = str(error)
            LOG.warning("fused GN kernel unavailable, using the torch path: %s", error)
        return _library


def uses_openmp() -> bool:
    """Whether the loaded kernel runs on OpenMP threads (torch's runtime) rather than its own std::threads."""
    lib = library()
    return bool(lib is not None and lib.gn_fused_uses_openmp())


def unavailable_reason() -> str | None:
    """Why :func:`library` returned None (None if it loaded or was not tried yet)."""
    return _load_error


def _ceil8(size: int) -> int:
    return (size + 7) // 8 * 8


def _pad(matrix: torch.Tensor, rows: int | None = None, cols: int | None = None) -> torch.Tensor:
    """Zero-pad a 2-D ``matrix`` to ``rows x cols`` (None: unchanged)."""
    rows = matrix.shape[0] if rows is None else rows
    cols = matrix.shape[1] if cols is None else cols
    out = matrix.new_zeros(rows, cols)
    out[: matrix.shape[0], : matrix.shape[1]] = matrix
    return out


def _kernel_matrix(blocks: list[torch.Tensor], in_rows: int | None, block_width: int) -> torch.Tensor:
    """``[out_k, in]`` weight blocks -> the kernel's ``[in (padded to in_rows), sum of padded outs]``."""
    return torch.cat([_pad(block.t(), in_rows, block_width) for block in blocks], dim=1)


@dataclass(frozen=True)
class FusedProgram:
    """The kernel's arguments for one set of weights (see the module docstring for the math)."""

    dims: torch.Tensor
    """int64 [8]: nodes, joints, edges, hidden, global hidden (padded), per-node head, state size, tile."""
    topology: torch.Tensor
    """int64 [3 E]: senders, receivers, edge_joints."""
    weights: tuple[torch.Tensor, ...]
    """float32 contiguous, in the kernel's order (enum Weight in fused_kernel.cpp)."""
    pointers: ctypes.Array
    state_dim: int
    num_joints: int

    def __call__(self, features: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``features [B, S]``, ``action [B, A]`` (model units, float32, CPU) -> delta ``[B, S]``."""
        return self._run(features, action, None)

    def step(self, state: torch.Tensor, action: torch.Tensor, io: FusedIo) -> torch.Tensor:
        """The whole model step: ``state [B, S]`` (SI, float32, CPU), ``action [B, A]`` -> next state ``[B, S]``
        (:meth:`gn_model.model.ForwardModel.predict_next` with the transforms of ``io``)."""
        return self._run(state, action, io)

    def _run(self, values: torch.Tensor, action: torch.Tensor, io: FusedIo | None) -> torch.Tensor:
        lib = library()
        assert lib is not None
        values = values.contiguous()
        action = action.contiguous()
        if values.dim() != 2 or action.dim() != 2 or values.shape[0] != action.shape[0]:
            raise ValueError(
                f"fused GN: inputs {tuple(values.shape)} and action {tuple(action.shape)} must be [B, S], [B, A]"
            )
        if values.shape[1] != self.state_dim or action.shape[1] != self.num_joints:
            raise ValueError(
                f"fused GN: inputs {tuple(values.shape)} / action {tuple(action.shape)}, "
                f"expected [B, {self.state_dim}] / [B, {self.num_joints}]"
            )
        out = values.new_empty(values.shape)
        program = (self.dims.data_ptr(), self.topology.data_ptr(), ctypes.addressof(self.pointers))
        arrays = (values.data_ptr(), action.data_ptr(), out.data_ptr(), values.shape[0], torch.get_num_threads())
        if io is None:
            code = lib.gn_fused_forward(*program, *arrays)
        else:
            code = lib.gn_fused_step(*program, ctypes.addressof(io.pointers), io.params.data_ptr(), *arrays)
        if code:
            raise RuntimeError(f"fused GN kernel refused its dimensions ({self.dims.tolist()})")
        return out


@dataclass(frozen=True)
class FusedIo:
    """A forward model's input and output transforms, as :func:`FusedProgram.step` applies them in the kernel."""

    arrays: tuple[torch.Tensor, ...]
    """float32 contiguous, in the kernel's order (enum IoArray in fused_kernel.cpp)."""
    pointers: ctypes.Array
    params: torch.Tensor
    """float32 [2]: clip (<= 0: none), renormalise quaternions (0 / 1)."""


def build_io(model: torch.nn.Module) -> FusedIo:
    """The transforms of ``model`` (a :class:`gn_model.model.ForwardModel` without link-frame features): its
    normaliser's statistics (identity when disabled), its relative-position mask, its quaternion renormalisation."""
    normaliser = model.normaliser
    state_dim, action_dim = model.structure.state_dim, model.structure.action_dim
    if normaliser.enabled:
        statistics = [
            normaliser.feature_mean,
            normaliser.feature_std,
            normaliser.action_mean,
            normaliser.action_std,
            normaliser.delta_mean,
            normaliser.delta_output_scale,
        ]
        clip = float(normaliser.clip)
    else:
        zeros, ones = torch.zeros(state_dim), torch.ones(state_dim)
        statistics = [zeros, ones, torch.zeros(action_dim), torch.ones(action_dim), zeros, ones]
        clip = 0.0
    arrays = tuple(a.detach().to("cpu", torch.float32).contiguous() for a in (*statistics, model.relative_mask))
    pointers = (ctypes.c_void_p * len(arrays))(*(a.data_ptr() for a in arrays))
    params = torch.tensor([clip, float(bool(model.config.renormalise_quaternions))], dtype=torch.float32)
    return FusedIo(arrays, pointers, params)


def model_io(model: torch.nn.Module) -> FusedIo:
    """:func:`build_io` of ``model``, cached until its statistics change (in place or replaced)."""
    normaliser = model.normaliser
    tensors = (
        normaliser.feature_mean,
        normaliser.feature_std,
        normaliser.action_mean,
        normaliser.action_std,
        normaliser.delta_mean,
        normaliser.delta_std,
        normaliser.delta_informative,
        model.relative_mask,
    )
    key = (
        tuple((t.data_ptr(), t._version) for t in tensors),
        normaliser.enabled,
        normaliser.clip,
        model.config.renormalise_quaternions,
    )
    cached = IOS.get(model)
    if cached is not None and cached[0] == key:
        return cached[1]
    io = build_io(model)
    IOS[model] = (key, io)
    return io


def supported(network: torch.nn.Module) -> str | None:
    """None if the kernel computes ``network``; otherwise why not (a short sentence)."""
    from gn_model.networks import GraphNetwork, PerNodeLinear

    if not isinstance(network, GraphNetwork):
        return "not a GraphNetwork"
    if network.core_steps != 1:
        return "core_steps != 1"
    for block in (network.block1, network.block2):
        for mlp in (block.edge_mlp, block.node_mlp):
            if mlp.norm is not None or len(mlp.rest) != 1:
                return "an f_e / f_n without exactly one hidden layer, or with LayerNorm"
    glob = network.block1.global_mlp
    if glob is None or glob.norm is not None or len(glob.rest) != 1:
        return "block 1's f_g without exactly one hidden layer, or with LayerNorm"
    structure = network.structure
    joints = network.edge_joints.tolist()
    if len(joints) != 2 * structure.num_joints or joints[: structure.num_joints] != joints[structure.num_joints :]:
        return "edges are not the two directions of each joint in order"
    if joints[: structure.num_joints] != list(range(structure.num_joints)):
        return "edge j is not joint j"
    if not isinstance(network.node_head, PerNodeLinear | torch.nn.Linear):
        return "unknown node head"
    if network.senders.device.type != "cpu":
        return "not on the CPU"
    return None


@torch.no_grad()
def build_program(network: torch.nn.Module, tile: int = TILE) -> FusedProgram:
    """The kernel's weights for ``network``'s current parameters (composed in float64)."""
    from gn_model.networks import PerNodeLinear

    reason = supported(network)
    if reason is not None:
        raise ValueError(f"the fused GN kernel does not cover this network: {reason}")
    f64 = torch.float64
    b1, b2 = network.block1, network.block2
    num_nodes, num_joints = network.structure.num_nodes, network.structure.num_joints
    senders, receivers = network.senders, network.receivers
    node_static = network.node_static.to(f64)
    edge_static = network.edge_static.to(f64)
    counts = network.scatter.to(f64).sum(dim=1, keepdim=True)  # incoming edges per node [N, 1]
    d = NODE_FEATURES

    def linear(layer: torch.nn.Linear) -> tuple[torch.Tensor, torch.Tensor]:
        return layer.weight.to(f64), layer.bias.to(f64)

    # block 1
    fg, fn = b1.global_size, b1.node_size
    we, be = linear(b1.edge_mlp.first)
    we_last, be_last = linear(b1.edge_mlp.rest[0])
    s0, r0, e0 = fg, fg + fn, fg + 2 * fn
    ce1 = (
        be
        + node_static.index_select(0, senders) @ we[:, s0 + d : r0].t()
        + node_static.index_select(0, receivers) @ we[:, r0 + d : e0].t()
        + edge_static @ we[:, e0 + 3 :].t()
    )
    wn, bn = linear(b1.node_mlp.first)
    wn_last, bn_last = linear(b1.node_mlp.rest[0])
    wn_agg = wn[:, fg + fn :]
    cn1 = bn + node_static @ wn[:, fg + d : fg + fn].t() + counts * (wn_agg @ be_last)
    wg, bg = linear(b1.global_mlp.first)
    wg2, bg2 = linear(b1.global_mlp.rest[0])
    latent_n = wn_last.shape[0]
    wg_nodes, wg_edges = wg[:, fg : fg + latent_n], wg[:, fg + latent_n :]
    bg1 = bg + num_nodes * (wg_nodes @ bn_last) + senders.numel() * (wg_edges @ be_last)

    # block 2 (its inputs: concat(block 1's output, G); globals concat(g1, zeros))
    latent_g = wg2.shape[0]
    g2, fn2 = b2.global_size, b2.node_size
    v, bv = linear(b2.edge_mlp.first)
    v_last, bv_last = linear(b2.edge_mlp.rest[0])
    s2, r2, e2 = g2, g2 + fn2, g2 + 2 * fn2
    latent_e = we_last.shape[0]
    ce2 = (
        bv
        + v[:, s2 : s2 + latent_n] @ bn_last
        + v[:, r2 : r2 + latent_n] @ bn_last
        + v[:, e2 : e2 + latent_e] @ be_last
        + node_static.index_select(0, senders) @ v[:, s2 + latent_n + d : r2].t()
        + node_static.index_select(0, receivers) @ v[:, r2 + latent_n + d : e2].t()
        + edge_static @ v[:, e2 + latent_e + 3 :].t()
    )
    u, bu = linear(b2.node_mlp.first)
    u_last, bu_last = linear(b2.node_mlp.rest[0])
    u_agg = u[:, g2 + fn2 :]
    cn2 = (
        bu
        + u[:, g2 : g2 + latent_n] @ bn_last
        + node_static @ u[:, g2 + latent_n + d : g2 + fn2].t()
        + counts * (u_agg @ bv_last)
    )

    # heads, through block 2's last layers
    head = network.node_head
    if isinstance(head, PerNodeLinear):
        head_weight = head.weight.to(f64) @ u_last  # [N, 13, H]
        head_bias = head.bias.to(f64) + (head.weight.to(f64) @ bu_last.view(-1, 1)).squeeze(-1)
    else:
        head_weight = (head.weight.to(f64) @ u_last).unsqueeze(0)  # [1, 13, H]
        head_bias = (head.bias.to(f64) + head.weight.to(f64) @ bu_last).expand(num_nodes, -1)
    joint_w, joint_b = linear(network.joint_head)
    joint_weight = joint_w @ v_last  # [2, H]
    joint_bias = joint_b + 2 * (joint_w @ bv_last)

    hidden, global_hidden = we.shape[0], wg.shape[0]
    hp, hgp = _ceil8(hidden), _ceil8(global_hidden)

    def rows(matrix: torch.Tensor, width: int) -> torch.Tensor:  # [R, C] constants padded to width
        return _pad(matrix, None, width)

    weights = [
        _kernel_matrix([we[:, s0 : s0 + d], we[:, r0 : r0 + d], wn[:, fg : fg + d]], None, hp),  # kX1 [13, 3H]
        _kernel_matrix([we[:, e0 : e0 + 3]], None, hp),  # kQ1 [3, H]
        rows(ce1, hp),  # kCe1 [E, H]
        _kernel_matrix([wn_agg @ we_last], hp, hp),  # kA1 [H, H]
        rows(cn1, hp),  # kCn1 [N, H]
        torch.cat(
            (_kernel_matrix([wg_nodes @ wn_last], hp, hgp), _kernel_matrix([wg_edges @ we_last], hp, hgp))
        ),  # kG1 [2H, Hg]
        rows(bg1.view(1, -1), hgp),  # kBg1
        _kernel_matrix([v[:, :latent_g] @ wg2, u[:, :latent_g] @ wg2], hgp, hp),  # kGG [Hg, 2H]
        torch.cat([rows((m[:, :latent_g] @ bg2).view(1, -1), hp) for m in (v, u)], dim=1),  # kBgg [1, 2H]
        _kernel_matrix(
            [
                v[:, s2 : s2 + latent_n] @ wn_last,
                v[:, r2 : r2 + latent_n] @ wn_last,
                u[:, g2 : g2 + latent_n] @ wn_last,
            ],
            hp,
            hp,
        ),  # kL2 [H, 3H]
        _kernel_matrix(
            [
                v[:, s2 + latent_n : s2 + latent_n + d],
                v[:, r2 + latent_n : r2 + latent_n + d],
                u[:, g2 + latent_n : g2 + latent_n + d],
            ],
            None,
            hp,
        ),  # kX2 [13, 3H]
        _kernel_matrix([v[:, e2 : e2 + latent_e] @ we_last], hp, hp),  # kEl [H, H]
        _kernel_matrix([v[:, e2 + latent_e : e2 + latent_e + 3]], None, hp),  # kQ2 [3, H]
        rows(ce2, hp),  # kCe2 [E, H]
        _kernel_matrix([u_agg @ v_last], hp, hp),  # kA2 [H, H]
        rows(cn2, hp),  # kCn2 [N, H]
        torch.cat([_kernel_matrix([w], hp, _NODE_OUT) for w in head_weight]),  # kHead [(N x) H, 16]
        rows(head_bias, _NODE_OUT),  # kHeadBias [N, 16]
        _kernel_matrix([joint_weight], hp, _JOINT_OUT),  # kJoint [H, 8]
        rows(joint_bias.view(1, -1), _JOINT_OUT),  # kJointBias
    ]
    weights_f32 = tuple(w.to(torch.float32).contiguous() for w in weights)
    pointers = (ctypes.c_void_p * len(weights_f32))(*(w.data_ptr() for w in weights_f32))
    state_dim = num_nodes * NODE_FEATURES + num_joints * JOINT_FEATURES
    dims = torch.tensor(
        [num_nodes, num_joints, senders.numel(), hp, hgp, int(isinstance(head, PerNodeLinear)), state_dim, tile],
        dtype=torch.int64,
    )
    topology = torch.cat((senders, receivers, network.edge_joints)).to(torch.int64).cpu().contiguous()
    return FusedProgram(dims, topology, weights_f32, pointers, state_dim, num_joints)
