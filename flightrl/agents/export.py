"""Export a trained actor (a `flightrl-policy-v1` file) to ONNX, TorchScript or a C header.

The actor is the deterministic MLP of :func:`flightrl.agents.networks.make_actor`:
``action = tanh(W_L f(... f(W_1 obs + b_1) ...) + b_L)``, float32, with ``f`` the policy's hidden
activation (relu | tanh | elu | silu). It takes the raw observation (the policy file stores no
normalisation or scaling of it) and returns an action in [-1, 1] per control.

Formats (:data:`FORMATS`) and the file each writes in the output folder, ``<stem>`` being the
policy file's name without ``.pt``:

    onnx         <stem>.onnx            torch's ONNX exporter (opset 18), input ``obs`` (batch, D),
                                        output ``action`` (batch, A); checked with onnxruntime
    torchscript  <stem>.torchscript.pt  ``torch.jit.script`` of the actor (loads in libtorch C++
                                        with ``torch::jit::load``); checked with ``torch.jit.load``
    c            <stem>.h               one dependency-free C99 header: the weights as
                                        ``static const float`` arrays and
                                        ``void flightrl_policy(const float *obs, float *action)``;
                                        no heap, no globals written; libm: ``tanhf`` (and
                                        ``expm1f`` for elu, ``expf`` for silu). Checked by
                                        compiling it with the system C compiler

Every export is checked against the loaded torch actor (``policy(obs)``) on the sets of
observations it is given (:class:`ParitySet`, :func:`check_parity`: the largest absolute action
difference must be within each set's tolerance, :data:`PARITY_TOL` = 1e-5 by default) and
writes ``<model file>.json`` beside the model: what the caller passes as ``metadata``
(observation layout, action mapping, rates; see ``flightrl.cli.export``), plus the network, the
source file and the parity results. A failed check removes the model and raises ValueError.

Float32 rounding sets the floor of any such check: the sums of a layer round differently in
torch, onnxruntime and a plain C loop, by about 6e-8 times the sum of |w x|. Over observations
a flight produces (errors of a few m, m/s, rad/s) the exports agree with torch to a few 1e-6;
at the env's clip bounds (+-100 per element) pre-activations reach ~1e3 and torch disagrees with
itself (a batch against one row at a time) by up to ~1e-4, which :func:`torch_self_diff`
reports next to each set's result.

Only continuous-action actors can be exported: a DQN (`flightrl-dqn-policy-v1`) or tabular
(`flightrl-qtable-v1`) policy file, a missing or corrupt file raise ValueError /
FileNotFoundError naming the file (:func:`read_policy`).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import shutil
import subprocess
import tempfile
import warnings
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from flightrl import atomic
from flightrl.agents.dqn import DQN_POLICY_FORMAT
from flightrl.agents.networks import ACTIVATIONS, AnchoredActor
from flightrl.agents.policy_file import POLICY_FORMAT, Policy, load_policy, torch_file_format
from flightrl.agents.qtable import QTABLE_FORMAT

FORMATS = ("onnx", "torchscript", "c")
SUFFIXES = {"onnx": ".onnx", "torchscript": ".torchscript.pt", "c": ".h"}
METADATA_FORMAT = "flightrl-export-v1"
PARITY_TOL = 1e-5  # largest allowed |action_export - action_torch|, action units (of [-1, 1])
ONNX_OPSET = 18
# libm functions the C header calls, by hidden activation (the output layer always uses tanhf).
C_LIBM = {"relu": ("tanhf",), "tanh": ("tanhf",), "elu": ("tanhf", "expm1f"),
          "silu": ("tanhf", "expf")}
C_FLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-pedantic")
_SPEC_KEYS = {"obs_dim", "act_dim", "hidden", "activation"}


# ------------------------------------------------------------------------------ the actor
@dataclass(frozen=True)
class Actor:
    """The actor as float32 arrays: ``weights[i]`` (out, in) and ``biases[i]`` (out,) per linear
    layer, ``activation`` after every hidden layer and tanh after the last."""

    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    activation: str
    # The trim anchor (flightrl.agents.anchor), (obs_dim,) each, or None: the action is then
    # tanh(z(obs) - z(obs * anchor_mask + anchor_fill)), z the layers before the output tanh.
    anchor_mask: np.ndarray | None = None
    anchor_fill: np.ndarray | None = None

    @property
    def obs_dim(self) -> int:
        return int(self.weights[0].shape[1])

    @property
    def act_dim(self) -> int:
        return int(self.weights[-1].shape[0])

    @property
    def hidden(self) -> tuple[int, ...]:
        return tuple(int(w.shape[0]) for w in self.weights[:-1])

    @property
    def n_params(self) -> int:
        return int(sum(w.size + b.size for w, b in zip(self.weights, self.biases, strict=True)))

    def describe(self) -> dict[str, Any]:
        """The network as JSON: sizes, activations, parameter count, input scaling."""
        return {"obs_dim": self.obs_dim, "act_dim": self.act_dim, "hidden": list(self.hidden),
                "activation": self.activation, "output": "tanh", "dtype": "float32",
                "parameters": self.n_params,
                "input_normalisation": "none: the network takes the raw observation",
                "formula": self.formula()}

    def formula(self) -> str:
        body = f"z(x) = W_L f(... f(W_1 x + b_1) ...) + b_L, f = {self.activation}"
        if self.anchor_mask is None:
            return f"action = tanh(z(obs)), {body}"
        zero = np.flatnonzero(self.anchor_mask == 0).tolist()
        one = np.flatnonzero(self.anchor_fill == 1).tolist()
        return (f"action = tanh(z(obs) - z(anchor(obs))), {body}; anchor(obs) is obs with "
                f"elements {_ranges(zero)} set to 0, then {one} to 1 (the trim anchor)")


def _ranges(indices: list[int]) -> str:
    """[0, 1, 2, 5] -> "0-2, 5"."""
    out, start = [], None
    for k, i in enumerate(indices):
        if start is None:
            start = i
        if k == len(indices) - 1 or indices[k + 1] != i + 1:
            out.append(f"{start}-{i}" if i > start else f"{i}")
            start = None
    return ", ".join(out)


def actor_of(policy: Policy) -> Actor:
    """The arrays of a loaded policy's actor; ValueError for anything but the layer pattern
    ``[Linear, activation] * n + [Linear, Tanh]`` of ``make_actor`` with finite weights, or a spec
    holding settings (e.g. an input normalisation) this exporter would not reproduce."""
    spec = dict(policy.spec)
    unknown = sorted(set(spec) - _SPEC_KEYS - {"obs_layout", "anchor"})
    if unknown:
        raise ValueError(f"policy spec has settings the exporter does not reproduce: {unknown}")
    activation = spec.get("activation")
    if activation not in ACTIVATIONS:
        raise ValueError(f"unknown activation {activation!r}; known: {', '.join(ACTIVATIONS)}")
    layers = list(policy.module)
    n = len(layers)
    ok = n >= 2 and n % 2 == 0 and isinstance(layers[-1], nn.Tanh)
    for i, layer in enumerate(layers[:-1]):
        want = nn.Linear if i % 2 == 0 else ACTIVATIONS[activation]
        ok = ok and type(layer) is want
    elu = [layer for layer in layers if isinstance(layer, nn.ELU)]
    if not ok or any(layer.alpha != 1.0 for layer in elu):
        raise ValueError("actor is not a make_actor MLP: "
                         + ", ".join(type(layer).__name__ for layer in layers))
    weights = tuple(layer.weight.detach().cpu().numpy().astype(np.float32) for layer in layers[::2])
    biases = tuple(layer.bias.detach().cpu().numpy().astype(np.float32) for layer in layers[::2])
    if not all(np.all(np.isfinite(a)) for a in weights + biases):
        raise ValueError("actor has non-finite weights")
    if not isinstance(policy.module, AnchoredActor):
        return Actor(weights, biases, activation)
    return Actor(weights, biases, activation, policy.module.anchor_mask.cpu().numpy().copy(),
                 policy.module.anchor_fill.cpu().numpy().copy())


# ------------------------------------------------------------------------------ reading
def _file_format(path: Path) -> str | None:
    """The ``format`` string stored in a torch policy file or a .npz Q-table, else None."""
    fmt = torch_file_format(path)
    if fmt is not None:
        return fmt
    try:  # not a torch file (or a corrupt one): maybe a Q-table (.npz)
        with np.load(path, allow_pickle=False) as f:
            return str(f["format"]) if "format" in f.files else None
    except Exception:
        return None


def read_policy(path: str | os.PathLike) -> Policy:
    """Load an exportable policy file (TD3/DDPG actor, `flightrl-policy-v1`) on the CPU.

    FileNotFoundError if missing; ValueError naming the file for a directory, a DQN or tabular
    policy (discrete actions: there is no actor to export), or a corrupt or foreign file."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path}: is a directory, not a policy file")
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such policy file")
    fmt = _file_format(path)
    if fmt == DQN_POLICY_FORMAT:
        raise ValueError(f"{path}: a DQN policy ({fmt}, discrete actions): only continuous-action "
                         f"actors ({POLICY_FORMAT}, TD3/DDPG) can be exported")
    if fmt == QTABLE_FORMAT:
        raise ValueError(f"{path}: a tabular Q-table policy ({fmt}, discrete actions): only "
                         f"continuous-action actors ({POLICY_FORMAT}, TD3/DDPG) can be exported")
    if fmt is None:
        load_policy(path)  # says why (empty, truncated, not a policy file) with a ValueError
        raise ValueError(f"{path}: not a flightrl policy file (unreadable or corrupt)")
    if fmt != POLICY_FORMAT:
        raise ValueError(f"{path}: not an exportable policy file (format {fmt!r}, want "
                         f"{POLICY_FORMAT!r})")
    return load_policy(path, device="cpu")


def sha256(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


# ------------------------------------------------------------------------------ writing
@contextlib.contextmanager
def _quiet_torch() -> Iterator[None]:
    """Silence torch's deprecation notices (torch.jit) and the ONNX exporter's log lines."""
    loggers = [logging.getLogger(n) for n in ("torch.onnx", "torch.export", "torch._export",
                                               "onnxscript", "torch.fx.experimental.symbolic_shapes")]
    levels = [lg.level for lg in loggers]
    try:
        for lg in loggers:
            lg.setLevel(logging.ERROR)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        for lg, lvl in zip(loggers, levels, strict=True):
            lg.setLevel(lvl)


def _onnx_modules() -> None:
    """ValueError naming what is missing when the ONNX tools are not installed."""
    import importlib.util

    missing = [m for m in ("onnx", "onnxscript", "onnxruntime") if importlib.util.find_spec(m) is None]
    if missing:
        raise ValueError(f"--format onnx needs {', '.join(missing)}: pip install 'flightrl[export]'")


def write_onnx(policy: Policy, path: str | os.PathLike) -> None:
    """The actor as an ONNX model (torch's exporter, dynamic batch): ``obs`` (batch, D) float32
    -> ``action`` (batch, A) float32."""
    _onnx_modules()
    path = Path(path)
    module = policy.module.cpu().eval()
    example = torch.zeros(2, int(policy.spec["obs_dim"]))
    with _quiet_torch(), atomic.staged(path) as tmp:
        try:
            program = torch.onnx.export(
                module, (example,), None, input_names=["obs"], output_names=["action"],
                dynamo=True, dynamic_shapes=({0: torch.export.Dim("batch")},),
                opset_version=ONNX_OPSET, verbose=False, optimize=True)
        except Exception as e:  # the exporter raises its own error types
            raise ValueError(f"ONNX export failed: {type(e).__name__}: {e}") from None
        program.save(os.fspath(tmp), external_data=False)


def write_torchscript(policy: Policy, path: str | os.PathLike) -> None:
    """The actor as a TorchScript module (``torch.jit.script``): (batch, D) -> (batch, A)."""
    import io

    module = policy.module.cpu().eval()
    buf = io.BytesIO()
    with _quiet_torch():
        torch.jit.save(torch.jit.script(module), buf)
    atomic.write_bytes(path, buf.getvalue())


def _c_float(x: np.float32) -> str:
    text = str(np.float32(x))  # the shortest decimal that reads back as this float32
    if np.float32(text) != x:
        raise AssertionError(f"float {x!r} does not round-trip as {text}")
    return text + "f"


def _c_array(name: str, a: np.ndarray, width: int = 100) -> str:
    """``static const float name[..][..] = {...};`` with rows wrapped at ``width`` columns."""
    dims = "".join(f"[{n}]" for n in a.shape)
    rows = a.reshape(-1, a.shape[-1])
    out = [f"static const float {name}{dims} = {{"]
    for r, row in enumerate(rows):
        line, lines = "    " + ("{" if a.ndim == 2 else ""), []
        for i, x in enumerate(row):
            item = _c_float(x) + ("," if i < len(row) - 1 else "")
            if len(line) + len(item) + 1 > width:
                lines.append(line.rstrip())
                line = "     "
            line += item + " "
        tail = ("}" if a.ndim == 2 else "") + ("," if a.ndim == 2 and r < len(rows) - 1 else "")
        lines.append(line.rstrip() + tail)
        out += lines
    out.append("};")
    return "\n".join(out)


_C_ACT = {
    "relu": "s > 0.0f ? s : 0.0f",
    "tanh": "tanhf(s)",
    "elu": "s > 0.0f ? s : expm1f(s)",  # alpha = 1 (nn.ELU's default)
    "silu": "s / (1.0f + expf(-s))",
}


def c_header(actor: Actor, title: str = "flightrl policy") -> str:
    """The C99 header text of :data:`FORMATS` ``c`` for ``actor``."""
    sizes = (actor.obs_dim, *actor.hidden, actor.act_dim)
    width = max(actor.hidden) if actor.hidden else 1
    libm = C_LIBM[actor.activation]
    arch = " -> ".join(str(s) for s in sizes)
    lines = [
        f"/* {title}",
        " *",
        f" * action = policy(obs): a {arch} MLP, {actor.activation} hidden layers, tanh output,",
        f" * float32, {actor.n_params} parameters. obs: FLIGHTRL_OBS_DIM floats, the raw observation",
        " * (no normalisation); action: FLIGHTRL_ACT_DIM floats in [-1, 1]. The observation layout,",
        " * units and frames and the action -> command mapping are in the .json file exported with",
        " * this header.",
        " *",
        " * Dependency-free C99: no heap, no static state (re-entrant), stack use "
        f"{2 * width * 4} bytes;",
        f" * libm: {', '.join(libm)} (link with -lm). Sums run in float, in index order. By default",
        " * flightrl_policy is static inline; define FLIGHTRL_POLICY_API (e.g. empty) before",
        " * including to give it external linkage.",
        *([" *", " * Anchored at trim: action = tanh(z(obs) - z(anchor(obs))), z the MLP before its",
           " * output tanh, anchor(obs) = obs * flightrl_anchor_mask + flightrl_anchor_fill."]
          if actor.anchor_mask is not None else []),
        " */",
        "#ifndef FLIGHTRL_POLICY_H",
        "#define FLIGHTRL_POLICY_H",
        "",
        "#include <math.h>",
        "",
        f"#define FLIGHTRL_OBS_DIM {actor.obs_dim}",
        f"#define FLIGHTRL_ACT_DIM {actor.act_dim}",
        "",
        "#ifndef FLIGHTRL_POLICY_API",
        "#define FLIGHTRL_POLICY_API static inline",
        "#endif",
        "",
        "#ifdef __cplusplus",
        'extern "C" {',
        "#endif",
        "",
    ]
    for i, (w, b) in enumerate(zip(actor.weights, actor.biases, strict=True)):
        lines += [f"/* layer {i}: {w.shape[1]} -> {w.shape[0]} */", _c_array(f"flightrl_w{i}", w),
                  _c_array(f"flightrl_b{i}", b), ""]
    anchored = actor.anchor_mask is not None
    if anchored:
        lines += ["/* the trim anchor: anchor(obs) = obs * mask + fill */",
                  _c_array("flightrl_anchor_mask", actor.anchor_mask),
                  _c_array("flightrl_anchor_fill", actor.anchor_fill), "",
                  "/* z(in): the network before its output tanh */",
                  "static void flightrl_policy_z(const float *in, float *out)"]
    else:
        lines.append("FLIGHTRL_POLICY_API void flightrl_policy(const float *obs, float *action)")
    body = ["{", f"    float h[2][{width}];", "    int i, j;"]
    n_layers = len(actor.weights)
    for k, w in enumerate(actor.weights):
        src = ("in" if anchored else "obs") if k == 0 else f"h[{(k - 1) % 2}]"
        last = k == n_layers - 1
        dst = ("out" if anchored else "action") if last else f"h[{k % 2}]"
        out_expr = ("s" if anchored else "tanhf(s)") if last else _C_ACT[actor.activation]
        body += [
            f"    for (i = 0; i < {w.shape[0]}; ++i) {{",
            f"        float s = flightrl_b{k}[i];",
            f"        for (j = 0; j < {w.shape[1]}; ++j) s += flightrl_w{k}[i][j] * {src}[j];",
            f"        {dst}[i] = {out_expr};",
            "    }",
        ]
    if n_layers == 1:
        body.insert(2, "    (void)h;")
    if anchored:
        body += [
            "}", "",
            "FLIGHTRL_POLICY_API void flightrl_policy(const float *obs, float *action)",
            "{",
            f"    float anchor[{actor.obs_dim}], z[{actor.act_dim}], z_anchor[{actor.act_dim}];",
            "    int i;",
            f"    for (i = 0; i < {actor.obs_dim}; ++i) "
            "anchor[i] = obs[i] * flightrl_anchor_mask[i] + flightrl_anchor_fill[i];",
            "    flightrl_policy_z(obs, z);",
            "    flightrl_policy_z(anchor, z_anchor);",
            f"    for (i = 0; i < {actor.act_dim}; ++i) action[i] = tanhf(z[i] - z_anchor[i]);",
        ]
    body += ["}", "", "#ifdef __cplusplus", "}", "#endif", "", "#endif /* FLIGHTRL_POLICY_H */", ""]
    return "\n".join(lines + body)


def write_c(policy: Policy, path: str | os.PathLike, title: str = "flightrl policy") -> None:
    """The actor as one C99 header (:func:`c_header`)."""
    atomic.write_bytes(path, c_header(actor_of(policy), title).encode())


# ------------------------------------------------------------------------------ running
def find_c_compiler() -> str | None:
    """``$CC``, else the first of cc, gcc, clang on PATH; None if there is none."""
    cc = os.environ.get("CC")
    if cc and shutil.which(cc):
        return shutil.which(cc)
    for name in ("cc", "gcc", "clang"):
        if shutil.which(name):
            return shutil.which(name)
    return None


def compile_c(sources: list[Path], exe: Path, include: Path, cc: str | None = None,
              flags: tuple[str, ...] = C_FLAGS) -> str:
    """Build ``exe`` from C ``sources`` with ``-I include`` and libm; returns the compiler's
    warnings (stderr). ValueError with the compiler's first error line if it fails."""
    cc = cc or find_c_compiler()
    if cc is None:
        raise ValueError("no C compiler found (set CC, or install gcc: apt-get install -y gcc)")
    cmd = [cc, *flags, f"-I{include}", *map(os.fspath, sources), "-o", os.fspath(exe), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        first = next((ln for ln in proc.stderr.splitlines() if "error" in ln), proc.stderr.strip())
        raise ValueError(f"C compile failed ({' '.join(cmd)}): {first}")
    return proc.stderr


_C_DRIVER = r"""/* Reads float32 observations from stdin, writes float32 actions to stdout. */
#include <stdio.h>
#include "{header}"

int main(void)
{{
    float obs[FLIGHTRL_OBS_DIM], action[FLIGHTRL_ACT_DIM];
    while (fread(obs, sizeof obs, 1, stdin) == 1) {{
        flightrl_policy(obs, action);
        if (fwrite(action, sizeof action, 1, stdout) != 1) return 1;
    }}
    return 0;
}}
"""


def c_runner(header: str | os.PathLike, cc: str | None = None,
             flags: tuple[str, ...] = C_FLAGS) -> Callable[[np.ndarray], np.ndarray]:
    """``run(obs (N, D) float32) -> actions (N, A)`` through the header compiled with ``flags``
    (a small driver program piping float32 rows through ``flightrl_policy``)."""
    header = Path(header).resolve()
    tmp = Path(tempfile.mkdtemp(prefix="flightrl-c-"))
    driver = tmp / "driver.c"
    driver.write_text(_C_DRIVER.format(header=header.name))
    exe = tmp / "driver"
    try:
        compile_c([driver], exe, header.parent, cc, flags)
    except Exception:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    text = header.read_text()
    act_dim = int(text.split("#define FLIGHTRL_ACT_DIM ", 1)[1].split()[0])

    def run(obs: np.ndarray) -> np.ndarray:
        data = np.ascontiguousarray(obs, dtype=np.float32)
        proc = subprocess.run([os.fspath(exe)], input=data.tobytes(), capture_output=True)
        if proc.returncode != 0:
            raise ValueError(f"compiled policy failed (exit {proc.returncode})")
        return np.frombuffer(proc.stdout, np.float32).reshape(-1, act_dim)

    run.cleanup = lambda: shutil.rmtree(tmp, ignore_errors=True)  # type: ignore[attr-defined]
    return run


def onnx_runner(path: str | os.PathLike, threads: int = 1) -> Callable[[np.ndarray], np.ndarray]:
    """``run(obs (N, D) float32) -> actions (N, A)`` with an onnxruntime CPU session."""
    _onnx_modules()
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    session = ort.InferenceSession(os.fspath(path), opts, providers=["CPUExecutionProvider"])

    def run(obs: np.ndarray) -> np.ndarray:
        return session.run(["action"], {"obs": np.ascontiguousarray(obs, dtype=np.float32)})[0]

    run.session = session  # type: ignore[attr-defined]
    return run


def torchscript_runner(path: str | os.PathLike) -> Callable[[np.ndarray], np.ndarray]:
    """``run(obs (N, D) float32) -> actions (N, A)`` with ``torch.jit.load``."""
    with _quiet_torch():
        module = torch.jit.load(os.fspath(path), map_location="cpu").eval()

    def run(obs: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            return module(torch.from_numpy(np.ascontiguousarray(obs, dtype=np.float32))).numpy()

    return run


def runner(fmt: str, path: str | os.PathLike) -> Callable[[np.ndarray], np.ndarray]:
    """The runner of an exported file of format ``fmt``."""
    return {"onnx": onnx_runner, "torchscript": torchscript_runner, "c": c_runner}[fmt](path)


def _checked_with(fmt: str) -> str:
    if fmt == "onnx":
        import onnxruntime

        return f"onnxruntime {onnxruntime.__version__} (CPUExecutionProvider)"
    if fmt == "torchscript":
        return f"torch.jit.load, torch {torch.__version__}"
    cc = find_c_compiler() or "cc"
    version = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout.splitlines()
    return f"{version[0] if version else cc}, {' '.join(C_FLAGS)}"


@dataclass
class ParitySet:
    """Observations (N, D) to check an export on, the tolerance (action units) and what they are."""

    name: str
    obs: np.ndarray
    tol: float = PARITY_TOL
    description: str = ""


def torch_self_diff(policy: Policy, obs: np.ndarray, n: int = 2000) -> float:
    """Largest |action| difference between the torch actor run on a batch and one row at a
    time (first ``n`` rows): float32 rounding of torch itself, a floor for any export."""
    obs = np.ascontiguousarray(obs[:n], dtype=np.float32)
    batch = np.asarray(policy(obs), np.float32).reshape(len(obs), -1)
    rows = np.stack([np.asarray(policy(x), np.float32).reshape(-1) for x in obs])
    return float(np.abs(batch - rows).max()) if len(obs) else 0.0


def check_parity(fmt: str, path: str | os.PathLike, policy: Policy,
                 sets: list[ParitySet]) -> dict[str, dict[str, Any]]:
    """Run the exported model and the torch actor (``policy(obs)`` on the batch) on each set;
    per set: the largest absolute action difference, the worst observation's index, whether it
    is <= the set's tolerance, and torch's own batch-vs-one-row difference (:func:`torch_self_diff`)."""
    run = runner(fmt, path)
    checked_with = _checked_with(fmt)
    out: dict[str, dict[str, Any]] = {}
    try:
        for ps in sets:
            obs = np.ascontiguousarray(ps.obs, dtype=np.float32)
            want = np.asarray(policy(obs), np.float32).reshape(len(obs), -1)
            got = run(obs)
            if got.shape != want.shape:
                raise ValueError(f"exported {fmt} model returns shape {got.shape}, torch {want.shape}")
            diff = np.abs(got.astype(np.float64) - want.astype(np.float64))
            worst = float(diff.max()) if np.all(np.isfinite(got)) else float("inf")
            out[ps.name] = {
                "observations": int(len(obs)), "description": ps.description,
                "max_abs_diff": worst, "tolerance": ps.tol, "passed": bool(worst <= ps.tol),
                "worst_index": int(np.argmax(diff.max(axis=1))),
                "torch_self_diff": torch_self_diff(policy, obs), "checked_with": checked_with}
    finally:
        if hasattr(run, "cleanup"):
            run.cleanup()
    return out


# ------------------------------------------------------------------------------ export
@dataclass
class ExportResult:
    """What :func:`export` wrote and measured."""

    model: Path
    metadata: Path
    parity: dict[str, dict[str, Any]]  # per ParitySet name, see check_parity
    info: dict[str, Any]  # the metadata as written


def output_paths(stem: str, fmt: str, out_dir: str | os.PathLike) -> tuple[Path, Path]:
    """(model file, metadata file) for a policy ``stem`` exported as ``fmt`` into ``out_dir``."""
    model = Path(out_dir) / f"{stem}{SUFFIXES[fmt]}"
    return model, model.with_name(model.name + ".json")


def prepare_out_dir(out_dir: str | os.PathLike) -> Path:
    """Create ``out_dir`` if needed and check that files can be written there (OSError if not)."""
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".export-write-test{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise OSError(f"cannot write to {out}: {e.strerror or e}") from None
    return out


def check_format(fmt: str) -> str:
    """``fmt`` if it is one of :data:`FORMATS`, else ValueError listing them."""
    if fmt not in FORMATS:
        raise ValueError(f"unknown export format {fmt!r}; choose one of {', '.join(FORMATS)}")
    return fmt


def export(policy: Policy, fmt: str, out_dir: str | os.PathLike, stem: str,
           checks: list[ParitySet], metadata: Mapping[str, Any] | None = None,
           source: str | os.PathLike | None = None) -> ExportResult:
    """Write ``policy``'s actor as ``fmt`` into ``out_dir``, check it on every set in ``checks``
    and write the metadata JSON beside it.

    ``metadata``: what the caller knows about the interface (observation layout, action mapping,
    rates, aircraft, training), stored as given; ``source``: the policy file, recorded with its
    SHA-256. ValueError for an unknown format, an actor that cannot be exported or a failed
    parity check (the model file is then removed); OSError if ``out_dir`` cannot be written."""
    check_format(fmt)
    actor = actor_of(policy)
    if not checks:
        raise ValueError("export needs at least one set of parity observations")
    for ps in checks:
        shape = np.shape(ps.obs)
        if len(shape) != 2 or shape[1] != actor.obs_dim or shape[0] == 0:
            raise ValueError(f"parity observations {ps.name!r} must be (N, {actor.obs_dim}), got {shape}")
    out = prepare_out_dir(out_dir)
    model, meta_path = output_paths(stem, fmt, out)
    if fmt == "onnx":
        write_onnx(policy, model)
    elif fmt == "torchscript":
        write_torchscript(policy, model)
    else:
        write_c(policy, model, title=f"flightrl policy {stem}: exported from "
                                     f"{Path(source).name if source else stem}")
    try:
        parity = check_parity(fmt, model, policy, checks)
    except Exception:
        model.unlink(missing_ok=True)
        raise
    failed = [(name, r) for name, r in parity.items() if not r["passed"]]
    if failed:
        model.unlink(missing_ok=True)
        name, r = failed[0]
        raise ValueError(f"{fmt} export does not match the torch actor on the {name} observations: "
                         f"max |diff| {r['max_abs_diff']:.3g} > {r['tolerance']:g} "
                         f"(observation {r['worst_index']})")
    from importlib.metadata import PackageNotFoundError, version

    try:
        flightrl_version = version("flightrl")
    except PackageNotFoundError:
        flightrl_version = "unknown"
    model_info: dict[str, Any] = {"file": model.name, "format": fmt, "dtype": "float32",
                                  "bytes": model.stat().st_size}
    if fmt == "onnx":
        model_info.update(opset=ONNX_OPSET, input={"name": "obs", "shape": ["batch", actor.obs_dim]},
                          output={"name": "action", "shape": ["batch", actor.act_dim]})
    elif fmt == "torchscript":
        model_info.update(input={"shape": ["batch", actor.obs_dim]},
                          output={"shape": ["batch", actor.act_dim]},
                          load="torch.jit.load(path) in Python, torch::jit::load(path) in libtorch C++")
    else:
        model_info.update(function="void flightrl_policy(const float *obs, float *action)",
                          obs_len=actor.obs_dim, action_len=actor.act_dim,
                          libm=list(C_LIBM[actor.activation]), heap="none",
                          build=f"cc {' '.join(C_FLAGS)} your_code.c -lm")
    info: dict[str, Any] = {"format": METADATA_FORMAT, "model": model_info,
                            "network": actor.describe()}
    if source is not None:
        info["source"] = {"policy": os.fspath(source), "sha256": sha256(source),
                          "policy_format": POLICY_FORMAT}
    info.update(dict(metadata or {}))
    info["parity"] = parity
    info["exported_by"] = {"flightrl": flightrl_version, "torch": torch.__version__}
    try:
        atomic.write_bytes(meta_path, (json.dumps(info, indent=2, allow_nan=False) + "\n").encode())
    except (OSError, ValueError):
        model.unlink(missing_ok=True)
        raise
    return ExportResult(model, meta_path, parity, info)
