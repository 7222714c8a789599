"""The one exception type for bad user input.

Every message is one line that names the offending field and says how to fix it, e.g.
``scenario.drones[1].start_m: the drone starts inside building 'tower'; move it outside``.
The CLI prints it as ``swarm: error: <message>`` and exits with status 2.
"""

from __future__ import annotations


class SwarmInputError(ValueError):
    """Bad input (a file, an argument or a field). The message is one line naming the field and the fix."""

    def __init__(self, field: str, problem: str, fix: str | None = None) -> None:
        self.field = field
        self.problem = problem
        self.fix = fix
        text = f"{field}: {problem}" + (f"; {fix}" if fix else "")
        super().__init__(" ".join(text.split()))
