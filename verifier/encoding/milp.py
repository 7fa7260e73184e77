"""A solver-neutral sparse MILP and the builder the encoders write into.

The model is ``maximise c @ v + offset`` subject to ``row_lower <= A v <= row_upper`` and
``col_lower <= v <= col_upper``, with ``integrality[j]`` marking binaries.  Encoders work with affine
expressions ``Expr`` over the builder's columns (rows ``coef @ v + const``), so a stable neuron costs no
variable and no row: it is an affine map of its input expression.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp


def pad_columns(C: np.ndarray, ncols: int) -> np.ndarray:
    """``C`` (k, c) widened with zero columns to ``(k, ncols)`` (``C`` itself when already that wide)."""
    if C.shape[1] == ncols:
        return C
    out = np.zeros((C.shape[0], ncols))
    out[:, : C.shape[1]] = C
    return out


@dataclass(frozen=True)
class Expr:
    """``k`` affine forms ``coef @ v[:ncols] + const`` over the first ``ncols`` builder columns.

    ``coef`` has shape ``(k, ncols)``, ``const`` shape ``(k,)``.
    """

    coef: np.ndarray
    const: np.ndarray

    @property
    def size(self) -> int:
        return self.coef.shape[0]

    def padded(self, ncols: int) -> np.ndarray:
        """``coef`` widened with zero columns to ``ncols``."""
        return pad_columns(self.coef, ncols)

    def affine(self, W: np.ndarray, b: np.ndarray | None = None) -> Expr:
        """``W @ self + b``; ``W`` has shape ``(k', k)``."""
        const = W @ self.const
        return Expr(W @ self.coef, const if b is None else const + b)

    def rows(self, idx: np.ndarray | slice) -> Expr:
        return Expr(self.coef[idx], self.const[idx])

    def __add__(self, other: Expr) -> Expr:
        n = max(self.coef.shape[1], other.coef.shape[1])
        return Expr(self.padded(n) + other.padded(n), self.const + other.const)

    def scale(self, s: float | np.ndarray) -> Expr:
        s = np.asarray(s, dtype=np.float64)
        if s.ndim == 0:
            return Expr(self.coef * s, self.const * s)
        return Expr(self.coef * s[:, None], self.const * s)

    @staticmethod
    def concat(exprs: list[Expr]) -> Expr:
        n = max(e.coef.shape[1] for e in exprs)
        return Expr(np.vstack([e.padded(n) for e in exprs]), np.concatenate([e.const for e in exprs]))

    @staticmethod
    def constant(values: np.ndarray) -> Expr:
        values = np.asarray(values, dtype=np.float64)
        return Expr(np.zeros((values.shape[0], 0)), values.copy())


@dataclass(frozen=True)
class Milp:
    """The assembled model (maximisation).  ``A`` is CSR of shape ``(rows, cols)``."""

    c: np.ndarray
    offset: float
    col_lower: np.ndarray
    col_upper: np.ndarray
    integrality: np.ndarray
    A: sp.csr_matrix
    row_lower: np.ndarray
    row_upper: np.ndarray

    @property
    def num_cols(self) -> int:
        return self.c.shape[0]

    @property
    def num_rows(self) -> int:
        return self.A.shape[0]

    @property
    def num_binaries(self) -> int:
        return int(self.integrality.sum())


@dataclass
class MilpBuilder:
    """Accumulates columns and constraint blocks; ``build`` assembles them in one pass."""

    _lower: list[np.ndarray] = field(default_factory=list)
    _upper: list[np.ndarray] = field(default_factory=list)
    _integer: list[np.ndarray] = field(default_factory=list)
    _blocks: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=list)
    num_cols: int = 0

    def add_vars(self, lower: np.ndarray, upper: np.ndarray, binary: bool = False) -> Expr:
        """New columns with the given bounds; returns the expression of exactly those columns."""
        lower = np.asarray(lower, dtype=np.float64)
        upper = np.asarray(upper, dtype=np.float64)
        k = lower.shape[0]
        start = self.num_cols
        self._lower.append(lower)
        self._upper.append(upper)
        self._integer.append(np.full(k, binary))
        self.num_cols += k
        coef = np.zeros((k, self.num_cols))
        coef[np.arange(k), start + np.arange(k)] = 1.0
        return Expr(coef, np.zeros(k))

    @property
    def num_binaries(self) -> int:
        """Binary columns so far."""
        return int(sum(int(b.sum()) for b in self._integer))

    def add_binaries(self, k: int) -> Expr:
        return self.add_vars(np.zeros(k), np.ones(k), binary=True)

    def add_constraints(self, expr: Expr, lower: np.ndarray | float, upper: np.ndarray | float) -> None:
        """``lower <= expr <= upper`` (use +-inf for one-sided rows)."""
        lo = np.broadcast_to(np.asarray(lower, dtype=np.float64), (expr.size,)) - expr.const
        hi = np.broadcast_to(np.asarray(upper, dtype=np.float64), (expr.size,)) - expr.const
        self._blocks.append((expr.coef, lo, hi))

    @property
    def num_blocks(self) -> int:
        """Constraint blocks so far (one per ``add_constraints`` call)."""
        return len(self._blocks)

    def keep_rows(self, blocks: list[int], keep: list[np.ndarray]) -> None:
        """Keep only the rows ``keep[i]`` (a boolean mask) of block ``blocks[i]``, dropping the others (e.g. valid
        but optional rows: bounds derived while they were present stay sound, since every true point satisfies
        them)."""
        for i, mask in zip(blocks, keep, strict=True):
            C, lo, hi = self._blocks[i]
            self._blocks[i] = (C[mask], lo[mask], hi[mask])

    def block_residuals(self, blocks: list[int], v: np.ndarray) -> list[np.ndarray]:
        """Per block, how far ``v`` (a point of every column) lies outside its rows (<= 0: inside)."""
        out = []
        for i in blocks:
            C, lo, hi = self._blocks[i]
            r = C @ v[: C.shape[1]]
            out.append(np.maximum(r - hi, lo - r))
        return out

    def without_blocks(self, blocks: list[int], objective: Expr) -> Milp:
        """``build(objective)`` without the blocks with these indices (the builder is unchanged)."""
        saved = self._blocks
        gone = set(blocks)
        self._blocks = [b for i, b in enumerate(saved) if i not in gone]
        try:
            return self.build(objective)
        finally:
            self._blocks = saved

    def col_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The current columns' bounds."""
        if not self._lower:
            return np.zeros(0), np.zeros(0)
        return np.concatenate(self._lower), np.concatenate(self._upper)

    def interval(self, expr: Expr) -> tuple[np.ndarray, np.ndarray]:
        """Interval bounds of ``expr`` over the column box (sound, cheap: the 'symbolic' bounds)."""
        lo, hi = self.col_bounds()
        C = expr.coef
        k = C.shape[1]
        pos, neg = np.maximum(C, 0.0), np.minimum(C, 0.0)
        return (expr.const + pos @ lo[:k] + neg @ hi[:k], expr.const + pos @ hi[:k] + neg @ lo[:k])

    def build(self, objective: Expr) -> Milp:
        """Assemble ``maximise objective`` (a 1-row expression) into a sparse ``Milp``."""
        n = self.num_cols
        lower, upper = self.col_bounds()
        integrality = np.concatenate(self._integer) if self._integer else np.zeros(0, bool)
        if self._blocks:
            A = sp.vstack([sp.csr_matrix(pad_columns(C, n)) for C, _, _ in self._blocks], format="csr")
            row_lower = np.concatenate([lo for _, lo, _ in self._blocks])
            row_upper = np.concatenate([hi for _, _, hi in self._blocks])
        else:
            A, row_lower, row_upper = sp.csr_matrix((0, n)), np.zeros(0), np.zeros(0)
        A.eliminate_zeros()
        c = pad_columns(objective.coef, n)[0]
        return Milp(c, float(objective.const[0]), lower, upper, integrality, A, row_lower, row_upper)
