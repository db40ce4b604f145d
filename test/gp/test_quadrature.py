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


"""Clenshaw-Curtis rules and the default node counts against scipy.integrate."""

from imgp_mapping.geometry.observations import Observations
from imgp_mapping.gp.kernels import expand_observations, Matern32, observation_covariance
from imgp_mapping.gp.quadrature import (clenshaw_curtis, composite_clenshaw_curtis,
                                        QuadratureConfig, QuadratureError)
import numpy as np
import pytest
from scipy import integrate

# (quadrature, relative tolerance between observations, on a segment's self-covariance):
# the default of the final factorisation and prediction, and the 3-node-per-panel rule of
# every Eq. 17 sweep (IMGPConfig.sweep_quadrature), whose error reaches 8 % between
# observations and 17 % on a short segment's self-covariance against scipy (2 nodes).
CONFIGS = {'default': (QuadratureConfig(), 1e-3, 1e-3),
           'sweep': (QuadratureConfig(panel_nodes=3, min_nodes=2), 0.1, 0.2)}
CONFIG = pytest.mark.parametrize('config', sorted(CONFIGS))


@pytest.mark.parametrize('n', [1, 2, 3, 5, 8, 17])
def test_rule_is_exact_for_polynomials(n):
    u, w = clenshaw_curtis(n)
    assert np.all(np.diff(u) > 0) and u.min() >= 0 and u.max() <= 1
    degree = max(n - 1, 1)
    for p in range(degree + 1):
        assert w @ u ** p == pytest.approx(1.0 / (p + 1), rel=1e-12)


def test_composite_rule_integrates_piecewise():
    u, w = composite_clenshaw_curtis(4, 5)
    assert u.shape == (4 * 4 + 1,)
    assert w.sum() == pytest.approx(1.0)
    # |u - 0.5|^3 has a kink at a panel end: exact on each panel of degree <= 4.
    assert w @ np.abs(u - 0.5) ** 3 == pytest.approx(1.0 / 32.0, rel=1e-12)
    with pytest.raises(QuadratureError):
        clenshaw_curtis(0)


def test_node_counts_follow_length_over_length_scale():
    q = QuadratureConfig()
    lengths = np.array([0.05, 0.3, 1.9, 4.0, 8.0])
    panels = q.panels(lengths, 1.0)
    nodes = q.nodes(lengths, 1.0)
    counts = panels * (nodes - 1) + 1
    assert np.all(np.diff(counts) >= 0) and counts[0] == q.panel_nodes
    few = QuadratureConfig(min_nodes=3)
    assert few.nodes(lengths[:1], 1.0)[0] == 3
    assert np.all(q.panels(lengths, 0.5) >= panels)
    with pytest.raises(QuadratureError):
        QuadratureConfig(panel_nodes=1)


def matern(r, ell):
    a = np.sqrt(3.0) / ell
    return (1.0 + a * r) * np.exp(-a * r)


def segment(start, end):
    return Observations(np.array([start], float), np.array([end], float), np.array([-1.0]),
                        np.array([True]), 'mean')


def point(x):
    return Observations(np.array([x], float), np.array([x], float), np.array([1.0]),
                        np.array([False]), 'mean')


def quadrature_cov(a, b, ell, quadrature=QuadratureConfig()):
    ns = expand_observations(Observations.concat([a, b]), length_scale=ell,
                             quadrature=quadrature)
    return observation_covariance(Matern32(ell, 1.0), ns)


def random_pairs(rng, kind, count):
    for _ in range(count):
        ell = rng.uniform(0.3, 3.0)
        o = rng.uniform(-4.0, 4.0, 2)
        th = rng.uniform(0.0, 2.0 * np.pi, 2)
        d = np.column_stack([np.cos(th), np.sin(th)])
        length = rng.uniform(0.1, 8.0, 2)
        s1, e1 = o, o + length[0] * d[0]
        if kind == 'shared':   # beams of one scan: common origin (the Matern kink)
            s2, e2 = o, o + length[1] * d[1]
        elif kind == 'random':
            s2 = o + rng.uniform(-2.0, 2.0, 2) * ell
            e2 = s2 + length[1] * d[1]
        else:                  # a hit point near the segment's end, or anywhere near
            s2 = e2 = (s1 + (length[0] + 0.1) * d[0] if rng.random() < 0.5
                       else o + rng.uniform(-3.0, 3.0, 2) * ell)
        yield ell, s1, e1, s2, e2


@CONFIG
@pytest.mark.parametrize('kind', ['shared', 'random'])
def test_segment_segment_matches_dblquad(kind, config):
    quadrature, rtol, _ = CONFIGS[config]
    rng = np.random.default_rng({'shared': 10, 'random': 11}[kind])
    for ell, s1, e1, s2, e2 in random_pairs(rng, kind, 8):
        def f(v, u):
            return matern(np.linalg.norm(s1 + u * (e1 - s1) - s2 - v * (e2 - s2)), ell)
        ref = integrate.dblquad(f, 0.0, 1.0, 0.0, 1.0, epsabs=1e-12, epsrel=1e-10)[0]
        got = quadrature_cov(segment(s1, e1), segment(s2, e2), ell, quadrature)[0, 1]
        assert got == pytest.approx(ref, rel=rtol)


@CONFIG
def test_segment_point_matches_quad(config):
    quadrature, rtol, _ = CONFIGS[config]
    rng = np.random.default_rng(12)
    for ell, s1, e1, x, _ in random_pairs(rng, 'point', 20):
        ref = integrate.quad(lambda u: matern(np.linalg.norm(s1 + u * (e1 - s1) - x), ell),
                             0.0, 1.0, epsabs=1e-13, epsrel=1e-11, limit=200)[0]
        got = quadrature_cov(segment(s1, e1), point(x), ell, quadrature)[0, 1]
        assert got == pytest.approx(ref, rel=rtol)


@CONFIG
def test_segment_self_covariance_matches_closed_form(config):
    quadrature, _, rtol = CONFIGS[config]
    # For a straight segment int int k(L |u - v|) du dv = 2 int_0^1 (1 - t) k(L t) dt.
    rng = np.random.default_rng(13)
    for _ in range(10):
        ell, length = rng.uniform(0.3, 3.0), rng.uniform(0.1, 8.0)
        ref = 2.0 * integrate.quad(lambda t: (1.0 - t) * matern(length * t, ell), 0.0, 1.0,
                                   epsabs=1e-13, epsrel=1e-12)[0]
        s = segment((0.0, 0.0), (length, 0.0))
        got = quadrature_cov(s, s, ell, quadrature)[0, 0]
        assert got == pytest.approx(ref, rel=rtol)


def test_composite_rule_rejects_no_panels():
    with pytest.raises(QuadratureError, match='at least one panel, got 0'):
        composite_clenshaw_curtis(0, 5)


@pytest.mark.parametrize('panels', [1, 3])
def test_composite_midpoint_rule_has_one_node_per_panel(panels):
    u, w = composite_clenshaw_curtis(panels, 1)
    np.testing.assert_allclose(u, (np.arange(panels) + 0.5) / panels)
    np.testing.assert_allclose(w, 1.0 / panels)
    # The midpoint rule is exact for lines on each panel.
    assert w @ (3 * u + 1) == pytest.approx(2.5, rel=1e-12)


@pytest.mark.parametrize('field, value, message', [
    ('panel_length', 0.0, 'panel_length must be > 0, got 0.0'),
    ('panel_length', -1.0, 'panel_length must be > 0, got -1.0'),
    ('panel_length', np.inf, 'panel_length must be > 0, got inf'),
    ('panel_length', np.nan, 'panel_length must be > 0, got nan'),
    ('panel_nodes', 1, r'panel_nodes must be in \[2, 1023\], got 1'),
    ('panel_nodes', 1024, r'panel_nodes must be in \[2, 1023\], got 1024'),
    ('min_nodes', 1, 'need 2 <= min_nodes <= panel_nodes, got 1'),
    ('min_nodes', 8, 'need 2 <= min_nodes <= panel_nodes, got 8'),
    ('max_panels', 0, 'max_panels must be >= 1, got 0'),
])
def test_config_rejects_out_of_range_values(field, value, message):
    with pytest.raises(QuadratureError, match=message):
        QuadratureConfig(**{field: value})


def test_config_accepts_its_boundaries():
    for kwargs in ({'panel_nodes': 2, 'min_nodes': 2}, {'panel_nodes': 1023},
                   {'min_nodes': 7}, {'max_panels': 1}, {'panel_length': 1e-3}):
        QuadratureConfig(**kwargs)
