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
"""Every point kernel: scikit-learn, finite differences, symmetry, K(X) = K(X, X), PSD."""

from gp_reference import KERNEL_IDS, KERNELS, profile, SquaredExponential
from imgp_mapping.gp.kernels import Kernel, Matern32
import numpy as np
import pytest
from sklearn.gaussian_process.kernels import ConstantKernel, Matern, RBF


def sklearn_kernel(kernel):
    base = (Matern(kernel.length_scale, nu=1.5) if isinstance(kernel, Matern32)
            else RBF(kernel.length_scale))
    return ConstantKernel(kernel.signal_var) * base


@pytest.mark.parametrize('kernel', KERNELS, ids=KERNEL_IDS)
def test_point_kernel_equals_sklearn(kernel):
    rng = np.random.default_rng(0)
    x, y = rng.uniform(0, 4, (15, 2)), rng.uniform(0, 4, (9, 2))
    ref = sklearn_kernel(kernel)
    np.testing.assert_allclose(kernel(x, y), ref(x, y), rtol=1e-12, atol=1e-14)
    k, dk = kernel(x, eval_gradient=True)
    k_ref, dk_ref = ref(x, eval_gradient=True)
    np.testing.assert_allclose(k, k_ref, rtol=1e-12)
    # sklearn orders the gradient (log constant, log length-scale).
    np.testing.assert_allclose(dk[..., 0], dk_ref[..., 1], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(dk[..., 1], dk_ref[..., 0], rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize('kernel', KERNELS, ids=KERNEL_IDS)
def test_point_kernel_invariants(kernel):
    rng = np.random.default_rng(1)
    x = rng.uniform(0, 3, (25, 2))
    k = kernel(x)
    np.testing.assert_array_equal(k, kernel(x, x))
    np.testing.assert_allclose(k, k.T, rtol=0, atol=0)
    np.testing.assert_allclose(kernel.diag(x), np.diag(k))
    assert np.linalg.eigvalsh(k).min() > -1e-10 * np.abs(k).max()
    r = np.array([0.0, 0.3, 1.7, 4.0])
    np.testing.assert_allclose(kernel.from_distance(r), [profile(kernel, v) for v in r],
                               rtol=1e-14)
    assert kernel.clone_with_theta(kernel.theta) == kernel


@pytest.mark.parametrize('kernel', KERNELS, ids=KERNEL_IDS)
def test_point_kernel_gradient_matches_finite_differences(kernel):
    rng = np.random.default_rng(1)
    x = rng.uniform(0, 3, (10, 2))
    k, dk = kernel(x, eval_gradient=True)
    np.testing.assert_array_equal(k, kernel(x))
    h = 1e-6
    for p in range(2):
        up = kernel.clone_with_theta(kernel.theta + h * np.eye(2)[p])(x)
        down = kernel.clone_with_theta(kernel.theta - h * np.eye(2)[p])(x)
        np.testing.assert_allclose(dk[..., p], (up - down) / (2 * h), atol=1e-8)
    r = rng.uniform(0.0, 5.0, 30)
    value, d_l = kernel.value_and_length_derivative(r)
    np.testing.assert_array_equal(value, kernel.from_distance(r))
    up = kernel.clone_with_theta(kernel.theta + [h, 0.0]).from_distance(r)
    down = kernel.clone_with_theta(kernel.theta - [h, 0.0]).from_distance(r)
    np.testing.assert_allclose(d_l, (up - down) / (2 * h), atol=1e-8)


def test_evaluate_unit_may_write_over_its_input():
    r = np.linspace(0.0, 3.0, 7)
    for kernel in KERNELS:
        expected = kernel.from_distance(r) / kernel.signal_var
        buf = r.copy()
        got = kernel.evaluate_unit(buf, out=buf, scratch=np.empty_like(r))
        np.testing.assert_allclose(got, expected, rtol=1e-15)


def test_a_kernel_is_one_class():
    assert issubclass(SquaredExponential, Kernel)
    with pytest.raises(TypeError):
        Kernel()
