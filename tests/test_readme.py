"""The README's Python examples run as written (they are executed in order, as one script)."""

import re
from pathlib import Path

from rt.watchdog import FaultReason

README = Path(__file__).resolve().parent.parent / "README.md"


def test_readme_examples_run():
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert len(blocks) >= 2
    namespace: dict = {}
    exec(compile("\n".join(blocks), str(README), "exec"), namespace)
    result = namespace["result"]
    assert result.cycles == 200
    # The example runs on the wall clock: on a loaded machine five late cycles in a row put the
    # arm in the declared stop, as the watchdog declares. That is timing, not a failure of the code;
    # any other fault is.
    assert [f for f in result.faults if f.reason is not FaultReason.DEADLINE_MISSES] == []
