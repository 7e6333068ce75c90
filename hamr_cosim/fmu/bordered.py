"""Order an implicit step's unknowns for the bordered block-diagonal LU of hamr_implicit_model.c.

The residual r(z) of a step has one equation per unknown (row i belongs with z_i).  Given the
unknowns that couple everything (the border: for the mechanics, the chassis coordinates through
which alone the legs interact), the rest falls apart into independent blocks: the connected
components of the Jacobian's sparsity graph without the border.  Ordering each block's unknowns
together and the border last makes the Jacobian

    [ D_1        C_1 ]
    [     ...    ... ]
    [ R_1  ...   S   ]

which the C side factors block by block (`HAMR_ARROW_*` macros).  The order is read off the
CasADi sparsity, so it follows the model: nothing is assumed about which unknown is which.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components


@dataclass(frozen=True)
class BorderedOrder:
    order: list[int]  # new position -> original unknown (and equation)
    blocks: int
    block_size: int
    border: int

    def defines(self) -> dict[str, int]:
        return {"HAMR_ARROW_BLOCKS": self.blocks, "HAMR_ARROW_BLOCK": self.block_size,
                "HAMR_ARROW_BORDER": self.border}


def bordered_order(jacobian: ca.Sparsity, border: list[int]) -> BorderedOrder:
    """The block order of a square Jacobian sparsity with the given border unknowns.

    Raises ValueError when the blocks differ in size (the C side takes equal blocks) or when
    there is a single block (nothing to gain)."""
    n = jacobian.size1()
    if jacobian.size2() != n:
        raise ValueError(f"the step's Jacobian must be square, got {n} x {jacobian.size2()}")
    rows, cols = jacobian.get_triplet()
    pattern = csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    pattern = pattern + pattern.T
    bordering = set(border)
    inner = [i for i in range(n) if i not in bordering]
    count, labels = connected_components(pattern[inner][:, inner], directed=False)
    blocks = [[inner[i] for i in np.flatnonzero(labels == c)] for c in range(count)]
    sizes = sorted({len(b) for b in blocks})
    if count < 2 or len(sizes) != 1:
        raise ValueError(f"the Jacobian without the border has {count} blocks of sizes {sizes}: "
                         "the bordered solver needs two or more blocks of one size")
    blocks.sort(key=min)
    order = [i for b in blocks for i in b] + list(border)
    return BorderedOrder(order, count, sizes[0], len(border))
