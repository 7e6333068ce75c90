"""The block order of an implicit step's unknowns (hamr_cosim.fmu.bordered)."""

import casadi as ca
import numpy as np
import pytest

from hamr_cosim.fmu.bordered import bordered_order


def _sparsity(n, pairs):
    rows = [i for i in range(n)] + [i for i, _ in pairs]
    cols = [i for i in range(n)] + [j for _, j in pairs]
    return ca.Sparsity.triplet(n, n, rows, cols)


def test_two_interleaved_blocks_around_a_border():
    # unknowns 1, 2, 3 and 4, 6, 7 form two blocks (one-sided couplings count); 0 and 5 couple
    # to both (the border)
    pairs = [(1, 3), (3, 2), (4, 6), (6, 7), (0, 1), (0, 4), (5, 3), (7, 5), (2, 0)]
    order = bordered_order(_sparsity(8, pairs), border=[0, 5])
    assert order.order == [1, 2, 3, 4, 6, 7, 0, 5]
    assert (order.blocks, order.block_size, order.border) == (2, 3, 2)


def test_unequal_blocks_are_refused():
    with pytest.raises(ValueError, match="sizes"):
        bordered_order(_sparsity(6, [(1, 2), (0, 1), (0, 3)]), border=[0])


def test_reordered_mechanics_jacobian_is_bordered_block_diagonal(model):
    """The mechanics' step: 4 legs of 8 coordinates and 6 loop multipliers around the chassis."""
    from hamr_cosim.fmu.build import fmu_spec

    spec = fmu_spec("sfb_mechanics")
    jac = next(f for f in spec.casadi_functions if f.name() == "imp_jacobian")
    residual = next(f for f in spec.casadi_functions if f.name() == "imp_residual")
    z, par = ca.SX.sym("z", 62), ca.SX.sym("par", residual.size1_in(1))
    pattern = np.array(ca.DM(ca.jacobian(residual(z, par), z).sparsity(), 1)) != 0
    assert jac.size_out(0) == (62, 62)
    assert (spec.defines["HAMR_ARROW_BLOCKS"], spec.defines["HAMR_ARROW_BLOCK"], spec.defines["HAMR_ARROW_BORDER"]) == (4, 14, 6)
    for b in range(4):
        rows = slice(14 * b, 14 * b + 14)
        outside = np.ones(62, bool)
        outside[rows] = False
        outside[56:] = False  # the chassis border
        assert not pattern[rows][:, outside].any()
        assert pattern[rows][:, rows].any()
