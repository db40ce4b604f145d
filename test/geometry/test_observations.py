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

"""Tests of scans to training observations (Alg. 1, lines 1-2; REP 117)."""

from imgp_mapping.geometry.observations import beams_to_observations, concat_beams
from imgp_mapping.geometry.observations import ObservationError, Observations, scan_to_beams
import numpy as np
import pytest


def _scan(ranges, **kwargs):
    angles = np.linspace(-np.pi / 2, np.pi / 2, len(ranges))
    args = {'range_min': 0.1, 'range_max': 8.0}
    args.update(kwargs)
    return scan_to_beams((1.0, 2.0, np.pi / 2), angles, np.asarray(ranges, float), **args)


def test_rep117_readings():
    beams = _scan([2.0, np.inf, np.nan, -np.inf, 0.05, 9.0, 8.0])
    # 2.0 and 8.0 return; +inf has no return; NaN, -inf and out-of-range are skipped.
    np.testing.assert_array_equal(beams.hit, [True, False, True])
    assert beams.returns == 2 and beams.no_returns == 1
    lengths = np.linalg.norm(beams.endpoints - beams.origins, axis=1)
    np.testing.assert_allclose(lengths, [2.0, 8.0, 8.0])
    # yaw pi/2 and beam angle -pi/2: the first beam points along +x.
    np.testing.assert_allclose(beams.endpoints[0], [3.0, 2.0], atol=1e-12)


def test_no_return_range_and_stride():
    beams = _scan([np.inf, 1.0, np.inf, 1.0, np.inf], no_return_range=5.0, beam_stride=2)
    assert len(beams) == 3 and not beams.hit.any()
    np.testing.assert_allclose(np.linalg.norm(beams.endpoints - beams.origins, axis=1), 5.0)


def test_integral_form_labels_hits_and_free_segments():
    beams = _scan([2.0, np.inf])
    obs = beams_to_observations(beams, stop_short=0.1, segment_form='integral')
    assert len(obs) == 3 and obs.n_points == 1 and obs.n_segments == 2
    np.testing.assert_array_equal(obs.is_segment, [False, True, True])
    np.testing.assert_allclose(obs.y, [1.0, -1.9, -8.0])
    np.testing.assert_allclose(obs.lengths, [0.0, 1.9, 8.0])
    np.testing.assert_allclose(obs.start[0], obs.end[0])


def test_mean_form_labels_segments_minus_one():
    obs = beams_to_observations(_scan([2.0, np.inf]), segment_form='mean')
    np.testing.assert_allclose(obs.y, [1.0, -1.0, -1.0])


def test_segment_shorter_than_stop_short_is_dropped_but_hit_kept():
    obs = beams_to_observations(_scan([0.15]), stop_short=0.2)
    assert obs.n_points == 1 and obs.n_segments == 0


def test_subset_concat_and_mismatch_errors():
    obs = beams_to_observations(concat_beams([_scan([2.0, 3.0]), _scan([np.inf])]))
    assert len(obs) == 5
    both = Observations.concat([obs.subset(np.array([0, 1])), obs.subset(obs.is_segment)])
    np.testing.assert_allclose(both.y, obs.y)
    with pytest.raises(ObservationError, match='mix'):
        Observations.concat([obs, beams_to_observations(_scan([1.0]), segment_form='mean')])
    with pytest.raises(ObservationError, match='differ in length'):
        scan_to_beams((0, 0, 0), np.zeros(3), np.zeros(2), range_min=0.0, range_max=1.0)
    with pytest.raises(ObservationError, match='pose'):
        scan_to_beams((0, np.nan, 0), np.zeros(1), np.ones(1), range_min=0.0, range_max=2.0)


def test_splitting_free_segments_keeps_each_beams_integral():
    beams = _scan([5.0, np.inf, 1.0])
    whole = beams_to_observations(beams, stop_short=0.1)
    split = beams_to_observations(beams, stop_short=0.1, max_segment_length=2.0)
    assert split.n_points == whole.n_points == 2
    # 4.9 m -> 3 pieces, 8 m -> 4 pieces, 0.9 m stays one.
    assert split.n_segments == 3 + 4 + 1
    assert np.all(split.lengths[split.is_segment] <= 2.0 + 1e-12)
    np.testing.assert_allclose(split.y[split.is_segment].sum(), whole.y[whole.is_segment].sum())
    np.testing.assert_allclose(split.y[split.is_segment], -split.lengths[split.is_segment])
    # The pieces tile the beam: each starts where the previous one ended.
    segs = split.subset(split.is_segment)
    np.testing.assert_allclose(segs.start[1:3], segs.end[0:2], atol=1e-12)
    mean = beams_to_observations(beams, segment_form='mean', max_segment_length=2.0)
    np.testing.assert_allclose(mean.y[mean.is_segment], -1.0)
    with pytest.raises(ObservationError, match='max_segment_length'):
        beams_to_observations(beams, max_segment_length=0.0)


def test_an_end_piece_pins_free_space_before_the_wall_and_keeps_the_integral():
    beams = _scan([5.0, np.inf, 0.4])
    whole = beams_to_observations(beams, stop_short=0.1)
    cut = beams_to_observations(beams, stop_short=0.1, end_piece_length=0.5)
    # the 4.9 m segment of the first return becomes 4.4 m + 0.5 m; the no-return beam (no
    # wall at its end) and the 0.3 m segment (shorter than the piece) stay whole
    assert cut.n_points == whole.n_points == 2 and cut.n_segments == whole.n_segments + 1
    segs = cut.subset(cut.is_segment)
    np.testing.assert_allclose(sorted(segs.lengths), sorted([4.4, 0.5, 8.0, 0.3]), atol=1e-12)
    np.testing.assert_allclose(segs.y.sum(), whole.y[whole.is_segment].sum())
    piece = int(np.argmin(np.abs(segs.lengths - 0.5)))
    rest = int(np.argmin(np.abs(segs.lengths - 4.4)))
    np.testing.assert_allclose(segs.start[piece], segs.end[rest], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(segs.end[piece] - beams.origins[0]), 4.9)
    # with max_segment_length the rest is split, the end piece kept
    both = beams_to_observations(beams, stop_short=0.1, end_piece_length=0.5,
                                 max_segment_length=2.0)
    assert both.n_segments == 3 + 1 + 4 + 1
    assert np.isclose(both.lengths[both.is_segment], 0.5).sum() == 1
    with pytest.raises(ObservationError, match='end_piece_length'):
        beams_to_observations(beams, end_piece_length=-1.0)


def test_no_scans_and_no_observations_concatenate_to_empty():
    beams = concat_beams([])
    assert len(beams) == 0 and beams.origins.shape == (0, 2) and beams.hit.dtype == bool
    obs = Observations.concat([])
    assert len(obs) == 0 and obs.start.shape == (0, 2) and obs.segment_form == 'integral'
    assert len(beams_to_observations(beams)) == 0
    assert Observations.empty('mean').segment_form == 'mean'


@pytest.mark.parametrize('range_min, range_max', [
    (-0.1, 1.0), (1.0, 1.0), (2.0, 1.0), (0.0, np.inf), (np.nan, 1.0)])
def test_bad_range_limits_are_rejected_with_their_values(range_min, range_max):
    with pytest.raises(ObservationError, match='range_min < range_max') as err:
        scan_to_beams((0, 0, 0), np.zeros(1), np.ones(1), range_min=range_min,
                      range_max=range_max)
    assert repr(range_min) in str(err.value) and repr(range_max) in str(err.value)


def test_range_min_zero_is_allowed():
    beams = scan_to_beams((0, 0, 0), np.zeros(2), np.array([0.0, 0.5]), range_min=0.0,
                          range_max=1.0)
    np.testing.assert_array_equal(beams.hit, [True, True])


@pytest.mark.parametrize('stride', [0, -1])
def test_beam_stride_below_one_is_rejected(stride):
    with pytest.raises(ObservationError, match=f'beam_stride must be >= 1, got {stride}'):
        _scan([1.0, 2.0], beam_stride=stride)


@pytest.mark.parametrize('start, end, y, is_segment', [
    ((2, 2), (2, 2), (3,), (3,)),
    ((3, 2), (2, 2), (3,), (3,)),
    ((3, 2), (3, 2), (3,), (2,)),
    ((3, 3), (3, 3), (3,), (3,)),
])
def test_observations_with_inconsistent_shapes_are_rejected(start, end, y, is_segment):
    with pytest.raises(ObservationError, match='inconsistent shapes') as err:
        Observations(np.zeros(start), np.zeros(end), np.zeros(y), np.zeros(is_segment, bool))
    assert f'start {start}' in str(err.value) and f'is_segment {is_segment}' in str(err.value)


def test_unknown_segment_form_is_rejected():
    with pytest.raises(ObservationError, match="got 'sum'"):
        Observations(np.zeros((1, 2)), np.zeros((1, 2)), np.ones(1), np.zeros(1, bool),
                     'sum')  # type: ignore[arg-type]
    with pytest.raises(ObservationError, match="got 'sum'"):
        beams_to_observations(_scan([1.0]), segment_form='sum')  # type: ignore[arg-type]


def test_negative_stop_short_is_rejected_and_zero_keeps_the_whole_beam():
    with pytest.raises(ObservationError, match='stop_short must be >= 0, got -0.1'):
        beams_to_observations(_scan([1.0]), stop_short=-0.1)
    obs = beams_to_observations(_scan([1.0]), stop_short=0.0)
    np.testing.assert_allclose(obs.lengths, [0.0, 1.0])


def test_midpoints_are_points_or_segment_centres():
    obs = beams_to_observations(_scan([2.0]), stop_short=0.0)
    # pose (1, 2), one beam at angle -pi/2 + yaw pi/2: along +x.
    np.testing.assert_allclose(obs.midpoints, [[3.0, 2.0], [2.0, 2.0]], atol=1e-12)
