"""Spaces that carry the token layout, so a features extractor can split observations without
magic numbers (docs/spec.md §6)."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from gymnasium import spaces

from .core import PRESENCE_INDEX

PENDING_PREFIX = "pending_"
"""Column names ``pending_0 … pending_{K-1}``: the queued commands, oldest first (docs/spec.md §7)."""
MASK_PREFIX = "mask_pending_"
"""Column names ``mask_pending_j``: 1 where ``pending_j`` holds a queued command (padded layout)."""


class TokenBox(spaces.Box):
    """A flat float32 ``Box`` of ``n_tokens`` equal-width tokens.

    ``columns`` names the token's columns; the presence flag (in ``[0, 1]``) is column
    ``presence_index``. It compares equal to any ``Box`` of the same shape and bounds, so SB3's
    space checks treat it as the plain ``Box`` it is.

    The padded delay layout (``max_delay``, issue 14) has ``n_pending`` pending-command columns
    from ``pending_index`` on and their ``n_pending`` validity masks from ``pending_mask_index``
    on (``None`` / 0 without it): an extractor zeroes every pending entry whose mask is 0.
    """

    def __init__(self, n_tokens: int, token_dim: int, columns: Sequence[str] | None = None, seed: Any = None) -> None:
        low = np.full((n_tokens, token_dim), -np.inf, dtype=np.float32)
        high = np.full((n_tokens, token_dim), np.inf, dtype=np.float32)
        low[:, PRESENCE_INDEX], high[:, PRESENCE_INDEX] = 0.0, 1.0
        super().__init__(low.reshape(-1), high.reshape(-1), dtype=np.float32, seed=seed)
        self.n_tokens, self.token_dim = int(n_tokens), int(token_dim)
        self.columns = tuple(columns) if columns is not None else tuple(f"c{j}" for j in range(token_dim))
        self.presence_index = PRESENCE_INDEX
        masks = [j for j, c in enumerate(self.columns) if c.startswith(MASK_PREFIX)]
        self.n_pending = len(masks)
        self.pending_index: int | None = self.columns.index(f"{PENDING_PREFIX}0") if masks else None
        self.pending_mask_index: int | None = masks[0] if masks else None
        start = self.pending_index or 0
        if masks and (masks != list(range(masks[0], masks[0] + len(masks)))
                      or self.columns[start:start + len(masks)]
                      != tuple(f"{PENDING_PREFIX}{j}" for j in range(len(masks)))):
            raise ValueError(f"the pending columns and their masks must be two contiguous blocks, got {self.columns}")

    def layout(self) -> dict[str, Any]:
        """Plain-JSON description of the token layout."""
        out = {"n_tokens": self.n_tokens, "token_dim": self.token_dim, "columns": list(self.columns),
               "presence_index": self.presence_index}
        if self.n_pending:
            out.update(n_pending=self.n_pending, pending_index=self.pending_index,
                       pending_mask_index=self.pending_mask_index)
        return out

    def __repr__(self) -> str:
        return f"TokenBox(n_tokens={self.n_tokens}, token_dim={self.token_dim})"


def token_layout(space: spaces.Space) -> tuple[int, int, int]:
    """``(n_tokens, token_dim, presence_index)`` of a token observation space."""
    if isinstance(space, TokenBox):
        return space.n_tokens, space.token_dim, space.presence_index
    raise ValueError(f"expected a TokenBox observation space (from sb3_cacc.envs), got {space!r}")


def action_box(low: np.ndarray, high: np.ndarray) -> spaces.Box:
    return spaces.Box(np.asarray(low, dtype=np.float32), np.asarray(high, dtype=np.float32), dtype=np.float32)
