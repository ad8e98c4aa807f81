"""ament_pep257 over the package, as ros2 package templates do."""

import pytest
from ament_pep257.main import main


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257():
    # numpydoc docstrings: summary on the first line (D212 style, not D213), as
    # python-control writes them, and no blank line after the last section.
    rc = main(argv=['--add-ignore', 'D213', 'D413', '--', 'afm_stage_sim', 'afm_msgs_py',
                    'afm_controllers', 'test'])
    assert rc == 0, 'Found code style errors / warnings'
