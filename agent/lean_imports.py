"""msgspec for a robot process, imported without typing_extensions: 1.2-1.8 MB and ~15 ms less an agent.

Where typing_extensions is installed (any environment with gymnasium, mypy, pydantic and the like:
this project's own dev and rl extras), msgspec's first import takes its `get_type_hints`, and with it
`inspect`, `ast` and `dis`. The robot's message and config Structs use `typing`'s forms only, which
`typing.get_type_hints` (msgspec's own fallback, what it uses where typing_extensions is absent, as on
a board's core-only install) reads the same. So the agent's entry module imports this module first:
typing_extensions is hidden while msgspec loads, then shown again, so a policy plugin may import it.

Nothing here changes a process that has imported msgspec or typing_extensions already (an in-process
run, a test).
"""

from __future__ import annotations

import sys

_hidden = "typing_extensions" not in sys.modules and "msgspec" not in sys.modules
if _hidden:
    sys.modules["typing_extensions"] = None  # type: ignore[assignment]  # `import` of it raises ImportError
try:
    import msgspec  # noqa: F401  (the import is the point)
finally:
    if _hidden:
        del sys.modules["typing_extensions"]
