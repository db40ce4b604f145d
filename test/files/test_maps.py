# Copyright 2026 The imgp_mapping Authors
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""Tests of the nav2 map files: format, orientation and round trip."""

from imgp_mapping.files.maps import (FREE_PIXEL, load_arrays, load_map, MapIOError,
                                     occupancy_values, OCCUPIED_PIXEL, read_pgm, save_map,
                                     UNKNOWN_PIXEL, write_pgm)
from imgp_mapping.geometry.grid import GridSpec
import numpy as np
import pytest
import yaml


@pytest.fixture
def example():
    grid = GridSpec(-1.2, 0.4, 0.2, width=5, height=3)
    prob = np.array([[0.9, 0.1, 0.5, 0.3, 0.7],
                     [0.05, 0.05, 0.05, 0.05, 0.05],
                     [0.99, 0.99, 0.2, 0.2, 0.2]])
    var = np.linspace(0.0, 1.4, 15).reshape(3, 5)
    unknown = np.zeros((3, 5), dtype=bool)
    unknown[1, 4] = True
    return grid, prob, var, unknown


def test_occupancy_values_rounds_and_marks_unknown():
    prob = np.array([[0.0, 0.004, 0.006], [1.0, np.nan, 0.5]])
    unknown = np.array([[False, False, False], [False, False, True]])
    np.testing.assert_array_equal(occupancy_values(prob, unknown), [[0, 0, 1], [100, -1, -1]])


def test_yaml_has_the_nav2_fields(tmp_path, example):
    grid, prob, var, unknown = example
    saved = save_map(tmp_path / 'sub' / 'map', grid, prob, var, unknown=unknown)
    meta = yaml.safe_load(saved.yaml.read_text())
    assert meta == {'image': 'map.pgm', 'mode': 'trinary', 'resolution': 0.2,
                    'origin': [-1.2, 0.4, 0.0], 'negate': 0, 'occupied_thresh': 0.65,
                    'free_thresh': 0.25}
    for path in (saved.pgm, saved.variance_pgm, saved.npz):
        assert path.exists()


def test_pgm_rows_are_flipped_and_pixels_trinary(tmp_path, example):
    grid, prob, var, unknown = example
    saved = save_map(tmp_path / 'map', grid, prob, var, unknown=unknown)
    raw = saved.pgm.read_bytes()
    assert raw.startswith(b'P5\n5 3\n255\n')
    image = read_pgm(saved.pgm)
    # Top image row = last grid row.
    np.testing.assert_array_equal(image[0], [OCCUPIED_PIXEL, OCCUPIED_PIXEL, FREE_PIXEL,
                                             FREE_PIXEL, FREE_PIXEL])
    np.testing.assert_array_equal(image[1], [FREE_PIXEL] * 4 + [UNKNOWN_PIXEL])
    np.testing.assert_array_equal(image[2], [OCCUPIED_PIXEL, FREE_PIXEL, UNKNOWN_PIXEL,
                                             UNKNOWN_PIXEL, OCCUPIED_PIXEL])


def test_nav2_loader_reads_back_what_was_saved(tmp_path, example):
    grid, prob, var, unknown = example
    saved = save_map(tmp_path / 'map', grid, prob, var, unknown=unknown)
    nav = load_map(saved.yaml)
    assert nav.grid == grid
    expected = np.where(prob >= 0.65, 100, np.where(prob <= 0.25, 0, -1))
    expected[unknown] = -1
    np.testing.assert_array_equal(nav.data, expected)


def test_variance_image_is_a_linear_scale(tmp_path, example):
    grid, prob, var, unknown = example
    saved = save_map(tmp_path / 'map', grid, prob, var, var_max=1.0)
    image = read_pgm(saved.variance_pgm)[::-1]
    np.testing.assert_array_equal(image, np.rint(255 * np.clip(var, 0, 1)).astype(np.uint8))


def test_npz_round_trip(tmp_path, example):
    grid, prob, var, _ = example
    saved = save_map(tmp_path / 'map', grid, prob, var)
    grid2, prob2, var2 = load_arrays(saved.npz)
    assert grid2 == grid
    np.testing.assert_array_equal(prob2, prob)
    np.testing.assert_array_equal(var2, var)


def test_pgm_with_comment_round_trips(tmp_path):
    image = np.arange(12, dtype=np.uint8).reshape(3, 4)
    path = tmp_path / 'x.pgm'
    write_pgm(path, image)
    raw = path.read_bytes()
    path.write_bytes(raw.replace(b'P5\n', b'P5\n# a comment\n', 1))
    np.testing.assert_array_equal(read_pgm(path), image)


def test_bad_inputs_are_refused(tmp_path, example):
    grid, prob, var, _ = example
    with pytest.raises(MapIOError, match='match the grid'):
        save_map(tmp_path / 'm', grid, prob[:2], var)
    with pytest.raises(MapIOError, match='free_thresh'):
        save_map(tmp_path / 'm', grid, prob, var, free_thresh=0.7)
    (tmp_path / 'bad.yaml').write_text('image: x.pgm\n')
    with pytest.raises(MapIOError, match='lacks'):
        load_map(tmp_path / 'bad.yaml')


def test_write_pgm_refuses_an_image_that_is_not_2d(tmp_path):
    with pytest.raises(MapIOError, match=r'2-D, got shape \(2, 3, 3\)'):
        write_pgm(tmp_path / 'x.pgm', np.zeros((2, 3, 3), dtype=np.uint8))
    assert not (tmp_path / 'x.pgm').exists()


@pytest.mark.parametrize('raw, message', [
    (b'', 'truncated PGM header'),
    (b'P5\n4 3\n', 'truncated PGM header'),
    (b'P5 # only a comment\n', 'truncated PGM header'),
    (b'P2\n1 1\n255\n7', r"magic b'P2'"),
    (b'P5\n1 1\n65535\n\x00\x07', 'maxval 65535'),
])
def test_read_pgm_refuses_what_it_cannot_read(tmp_path, raw, message):
    path = tmp_path / 'x.pgm'
    path.write_bytes(raw)
    with pytest.raises(MapIOError, match=message):
        read_pgm(path)


def test_read_pgm_header_fields_may_be_split_by_any_whitespace(tmp_path):
    path = tmp_path / 'x.pgm'
    path.write_bytes(b'P5 2\t1\r\n# two pixels\n 255\n\x05\x06')
    np.testing.assert_array_equal(read_pgm(path), [[5, 6]])


@pytest.mark.parametrize('var_max', [0.0, -1.0, np.inf, np.nan])
def test_save_map_refuses_a_bad_var_max(tmp_path, example, var_max):
    grid, prob, var, _ = example
    with pytest.raises(MapIOError, match=f'var_max must be a finite number > 0, got {var_max}'):
        save_map(tmp_path / 'm', grid, prob, var, var_max=var_max)


def _write_yaml(path, **meta):
    base = {'image': 'map.pgm', 'resolution': 0.5, 'origin': [1.0, 2.0, 0.0], 'negate': 0,
            'occupied_thresh': 0.65, 'free_thresh': 0.25}
    base.update(meta)
    path.write_text(yaml.safe_dump(base))
    return path


def test_load_map_refuses_a_yaml_that_is_not_a_mapping(tmp_path):
    path = tmp_path / 'list.yaml'
    path.write_text('- image\n- map.pgm\n')
    with pytest.raises(MapIOError, match="not a mapping: '.*list.yaml'"):
        load_map(path)


@pytest.mark.parametrize('mode', ['scale', 'raw'])
def test_load_map_refuses_modes_other_than_trinary(tmp_path, mode):
    with pytest.raises(MapIOError, match=f"only mode trinary is supported, got '{mode}'"):
        load_map(_write_yaml(tmp_path / 'm.yaml', mode=mode))


def test_load_map_reads_an_absolute_image_path_and_the_negate_rule(tmp_path):
    # One row, image order: black, mid grey, white.
    image = np.array([[0, 128, 255]], dtype=np.uint8)
    write_pgm(tmp_path / 'elsewhere.pgm', image)
    sub = tmp_path / 'sub'
    sub.mkdir()
    plain = load_map(_write_yaml(sub / 'plain.yaml', image=str(tmp_path / 'elsewhere.pgm'),
                                 mode='Trinary'))
    np.testing.assert_array_equal(plain.data, [[100, -1, 0]])
    assert plain.grid == GridSpec(1.0, 2.0, 0.5, width=3, height=1)
    negated = load_map(_write_yaml(sub / 'neg.yaml', image=str(tmp_path / 'elsewhere.pgm'),
                                   negate=1))
    np.testing.assert_array_equal(negated.data, [[0, -1, 100]])


@pytest.mark.parametrize('content, reason', [
    (b'P5\n# a comment with no end', 'comment runs to the end'),
    (b'P5\nx 1\n255\n\x00', 'must be integers'),
    (b'P5\n-1 1\n255\n\x00', 'must be positive'),
    (b'P5\n2 0\n255\n\x00', 'must be positive'),
    (b'P5\n3 2\n255\n\x00\x00', 'pixel data short'),
])
def test_read_pgm_refuses_a_malformed_file_with_its_path(tmp_path, content, reason):
    path = tmp_path / 'bad.pgm'
    path.write_bytes(content)
    with pytest.raises(MapIOError, match=reason) as err:
        read_pgm(path)
    assert str(path) in str(err.value)
