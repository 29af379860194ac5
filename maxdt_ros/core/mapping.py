"""The inter-state mapping chi_S (paper Eq. 7): apply it to batches, carry its metadata, save it."""

from __future__ import annotations

import json
import os

import numpy as np

__all__ = ["InterStateMapping", "procrustes_score", "procrustes_text"]

_ARRAYS = ("chi_s", "chi_s_pinv", "alpha_s", "alpha_t", "source_offset", "target_offset")


def _matrix(value, shape, name: str) -> np.ndarray:
    arr = np.array(value, dtype=np.float64)  # a copy: the mapping owns its arrays
    if arr.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: contains non-finite values")
    arr.setflags(write=False)
    return arr


class InterStateMapping:
    """chi_S, source -> target, and its pseudo-inverse chi_S^+, target -> source.

    Row convention (states are rows, the paper's columns transposed)::

        to_target(x) = target_offset + (x - source_offset) @ chi_s.T
        to_source(y) = source_offset + (y - target_offset) @ chi_s_pinv.T

    with chi_s = pinv(alpha_t.T) @ alpha_s.T and chi_s_pinv = pinv(alpha_s.T) @ alpha_t.T.
    The aligners of :mod:`maxdt_ros.core.align` set the offsets to the systems' goals, so the
    source goal maps to the target goal (zero goals: zero offsets); :func:`~maxdt_ros.core.uma.align`
    called directly with ``center=True`` uses the domain means. The latent embedding of a source
    state is (x - source_offset) @ alpha_s. ``metadata["warnings"]`` (aligners of ``core.align``):
    what the aligner found doubtful about the traces or the fit, one sentence each.

    Parameters
    ----------
    chi_s : array_like, shape (m_T, m_S)
    chi_s_pinv : array_like, shape (m_S, m_T)
    alpha_s : array_like, shape (m_S, d)
    alpha_t : array_like, shape (m_T, d)
    source_offset : array_like, shape (m_S,), optional
    target_offset : array_like, shape (m_T,), optional
    metadata : dict, optional
        JSON-serialisable: source/target domain names, dims, k, mu, d, feature map,
        Procrustes score, and so on.
    """

    def __init__(self, chi_s, chi_s_pinv, alpha_s, alpha_t, *, source_offset=None, target_offset=None, metadata=None):
        a_s = np.asarray(alpha_s)
        a_t = np.asarray(alpha_t)
        if a_s.ndim != 2 or a_t.ndim != 2 or a_s.shape[1] != a_t.shape[1]:
            raise ValueError(
                f"alpha_s and alpha_t must be (m_S, d) and (m_T, d) with the same d, got {a_s.shape} and {a_t.shape}"
            )
        m_s, d = a_s.shape
        m_t = a_t.shape[0]
        self.alpha_s = _matrix(a_s, (m_s, d), "alpha_s")
        self.alpha_t = _matrix(a_t, (m_t, d), "alpha_t")
        self.chi_s = _matrix(chi_s, (m_t, m_s), "chi_s")
        self.chi_s_pinv = _matrix(chi_s_pinv, (m_s, m_t), "chi_s_pinv")
        self.source_offset = _matrix(np.zeros(m_s) if source_offset is None else source_offset, (m_s,), "source_offset")
        self.target_offset = _matrix(np.zeros(m_t) if target_offset is None else target_offset, (m_t,), "target_offset")
        meta = dict(metadata or {})
        try:
            json.dumps(meta, allow_nan=True)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"metadata must be JSON-serialisable: {exc}") from None
        self.metadata = meta

    # ------------------------------------------------------------------ shape

    @property
    def source_dim(self) -> int:
        """m_S, the source feature dimension."""
        return self.alpha_s.shape[0]

    @property
    def target_dim(self) -> int:
        """m_T, the target feature dimension."""
        return self.alpha_t.shape[0]

    @property
    def latent_dim(self) -> int:
        """d, the dimension of the shared embedding."""
        return self.alpha_s.shape[1]

    # ------------------------------------------------------------------ apply

    @staticmethod
    def _batch(x, width: int, what: str):
        arr = np.asarray(x, dtype=np.float64)
        single = arr.ndim == 1
        if single:
            arr = arr[None, :]
        if arr.ndim != 2 or arr.shape[1] != width:
            raise ValueError(f"{what}: expected shape (n, {width}) or ({width},), got {np.shape(x)}")
        if not np.all(np.isfinite(arr)):
            bad = np.argwhere(~np.isfinite(arr))[0]
            where = tuple(int(i) for i in bad)
            raise ValueError(f"{what}: non-finite value {float(arr[where])!r} at index {where}")
        return arr, single

    def to_target(self, states_source) -> np.ndarray:
        """Map source states (n, m_S) -- or one state (m_S,) -- to the target space with chi_S."""
        x, single = self._batch(states_source, self.source_dim, "states_source")
        y = (x - self.source_offset) @ self.chi_s.T + self.target_offset
        return y[0] if single else y

    def to_source(self, states_target) -> np.ndarray:
        """Map target states (n, m_T) -- or one state (m_T,) -- to the source space with chi_S^+."""
        y, single = self._batch(states_target, self.target_dim, "states_target")
        x = (y - self.target_offset) @ self.chi_s_pinv.T + self.source_offset
        return x[0] if single else x

    def embed_source(self, states_source) -> np.ndarray:
        """Latent coordinates (n, d) of source states: (x - source_offset) @ alpha_s."""
        x, single = self._batch(states_source, self.source_dim, "states_source")
        z = (x - self.source_offset) @ self.alpha_s
        return z[0] if single else z

    def embed_target(self, states_target) -> np.ndarray:
        """Latent coordinates (n, d) of target states: (y - target_offset) @ alpha_t."""
        y, single = self._batch(states_target, self.target_dim, "states_target")
        z = (y - self.target_offset) @ self.alpha_t
        return z[0] if single else z

    # ------------------------------------------------------------------ serialise

    def to_dict(self) -> dict:
        """Plain-Python form (nested lists, JSON-safe); ``from_dict`` inverts it exactly."""
        out = {name: getattr(self, name).tolist() for name in _ARRAYS}
        out["metadata"] = json.loads(json.dumps(self.metadata))
        return out

    @classmethod
    def from_dict(cls, data: dict) -> "InterStateMapping":
        """Rebuild a mapping from :meth:`to_dict` output (or an equivalent message)."""
        missing = [name for name in _ARRAYS[:4] if name not in data]
        if missing:
            raise ValueError(f"mapping dict lacks {missing}")
        return cls(
            data["chi_s"],
            data["chi_s_pinv"],
            data["alpha_s"],
            data["alpha_t"],
            source_offset=data.get("source_offset"),
            target_offset=data.get("target_offset"),
            metadata=data.get("metadata"),
        )

    def save(self, path) -> None:
        """Write the mapping to ``path`` as ``.npz`` (arrays bit-exact, metadata as JSON)."""
        arrays = {name: getattr(self, name) for name in _ARRAYS}
        with open(os.fspath(path), "wb") as fh:
            np.savez(fh, metadata=np.array(json.dumps(self.metadata, allow_nan=True)), **arrays)

    @classmethod
    def load(cls, path) -> "InterStateMapping":
        """Read a mapping written by :meth:`save`."""
        with np.load(os.fspath(path), allow_pickle=False) as data:
            missing = [name for name in _ARRAYS + ("metadata",) if name not in data.files]
            if missing:
                raise ValueError(f"{os.fspath(path)}: not an InterStateMapping file, lacks {missing}")
            arrays = {name: data[name] for name in _ARRAYS}
            metadata = json.loads(str(data["metadata"]))
        return cls(
            arrays["chi_s"],
            arrays["chi_s_pinv"],
            arrays["alpha_s"],
            arrays["alpha_t"],
            source_offset=arrays["source_offset"],
            target_offset=arrays["target_offset"],
            metadata=metadata,
        )

    def __eq__(self, other) -> bool:
        if not isinstance(other, InterStateMapping):
            return NotImplemented
        return all(np.array_equal(getattr(self, n), getattr(other, n)) for n in _ARRAYS) and json.dumps(
            self.metadata, sort_keys=True
        ) == json.dumps(other.metadata, sort_keys=True)

    __hash__ = None

    def __repr__(self) -> str:
        src = self.metadata.get("source_domain", "source")
        tgt = self.metadata.get("target_domain", "target")
        return f"InterStateMapping({src} [{self.source_dim}] -> {tgt} [{self.target_dim}], d={self.latent_dim})"


def procrustes_score(metadata: dict) -> float | None:
    """The mapping's Procrustes score, or None where its aligner has none (no embedding: NaN or absent)."""
    try:
        value = float(metadata.get("procrustes"))
    except (TypeError, ValueError):
        return None
    return value if value == value else None


def procrustes_text(metadata: dict) -> str:
    """The mapping's Procrustes score for a log line, or why it has none (aligners without an embedding)."""
    value = procrustes_score(metadata)
    if value is not None:
        return f"Procrustes score {value:.4g}"
    return f"no Procrustes score: aligner {metadata.get('aligner', '?')} has no embedding"
