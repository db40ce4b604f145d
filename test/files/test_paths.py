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

"""Names confined to a folder (:mod:`imgp_mapping.files.paths`), on real files and links."""

from imgp_mapping.files.paths import inside, PathError
import pytest


def test_names_inside_the_folder_are_joined_to_it(tmp_path):
    assert inside(tmp_path, 'map') == tmp_path / 'map'
    assert inside(tmp_path, 'a/b/map.yaml') == tmp_path / 'a' / 'b' / 'map.yaml'
    assert inside(tmp_path / 'not_yet', 'map') == tmp_path / 'not_yet' / 'map'
    (tmp_path / 'real').mkdir()
    (tmp_path / 'alias').symlink_to(tmp_path / 'real', target_is_directory=True)
    assert inside(tmp_path, 'alias/map') == tmp_path / 'alias' / 'map'  # a link that stays


@pytest.mark.parametrize('name, match', [
    ('', 'relative'), ('/etc/passwd', 'relative'), ('../x', r"'\.\.'"),
    ('a/../../x', r"'\.\.'"), ('a/..', r"'\.\.'")])
def test_absolute_names_and_dot_dot_are_refused(tmp_path, name, match):
    with pytest.raises(PathError, match=match):
        inside(tmp_path, name)


def test_links_that_point_out_are_refused(tmp_path):
    root, out = tmp_path / 'root', tmp_path / 'out'
    root.mkdir()
    out.mkdir()
    (root / 'folder').symlink_to(out, target_is_directory=True)
    (root / 'file.yaml').symlink_to(out / 'file.yaml')  # dangling: written through, it lands out
    (root / 'loop').symlink_to(root, target_is_directory=True)
    for name in ('folder/map', 'file.yaml'):
        with pytest.raises(PathError, match='leaves'):
            inside(root, name)
    assert inside(root, 'loop/map') == root / 'loop' / 'map'
