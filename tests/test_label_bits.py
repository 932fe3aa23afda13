"""The label mask packed for the GPU (volume/label_bits.py): every voxel's bit where the shader
reads it, odd depths padded with unset bits, and the label's cells from the booleans as from 0/1
floats."""

import numpy as np
import pytest


@pytest.mark.parametrize("shape", [(3, 4, 1), (5, 2, 15), (4, 3, 16), (2, 6, 17), (3, 3, 70)])
def test_pack_holds_every_voxel_where_the_shader_reads_it(shape):
    from mida_paint.constants import LABEL_BITS
    from mida_paint.volume import label_bits
    mask = np.random.default_rng(sum(shape)).random(shape) < 0.4
    packed = label_bits.pack(mask)
    assert packed.dtype == np.float32 and packed.shape == label_bits.packed_shape(shape)
    assert packed.shape[2] == -(-shape[2] // LABEL_BITS)
    assert np.array_equal(label_bits.unpack(packed, shape), mask)
    # the texel of (i, j, k) is the sum of 2^(k % LABEL_BITS) over its set voxels, below 2^LABEL_BITS
    i, j, k = (n - 1 for n in shape)
    expected = sum(2 ** (kk % LABEL_BITS) for kk in range(k - k % LABEL_BITS, k + 1) if mask[i, j, kk])
    expected += sum(2 ** (kk % LABEL_BITS) for kk in range(k + 1, min(shape[2], k - k % LABEL_BITS + LABEL_BITS))
                    if mask[i, j, kk])
    assert packed[i, j, k // LABEL_BITS] == expected < 2 ** LABEL_BITS


def test_full_and_empty_masks():
    from mida_paint.constants import LABEL_BITS
    from mida_paint.volume import label_bits
    full = label_bits.pack(np.ones((2, 2, LABEL_BITS + 3), bool))
    assert np.all(full[:, :, 0] == 2 ** LABEL_BITS - 1) and np.all(full[:, :, 1] == 7)   # padding unset
    assert not label_bits.pack(np.zeros((2, 2, 5), bool)).any()


def test_label_cells_from_booleans_match_the_float_mask():
    from mida_paint.volume import macro
    mask = np.random.default_rng(3).random((19, 9, 23)) < 0.2
    for size in ((8, 8, 8), (8, 8, 1), (4, 2, 2)):
        assert np.array_equal(macro.min_max_cells(mask, size), macro.min_max_cells(mask.astype(np.float32), size))
