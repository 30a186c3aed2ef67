"""The one error type of the scenario format, so that callers can tell bad data from bugs."""

from __future__ import annotations

from typing import Optional, Sequence

# A converter author wants to see every problem at once, but not thousands of lines.
_MAX_LISTED_PROBLEMS = 20


class ScenarioFormatError(ValueError):
    """A scenario (file or in-memory) breaks the format; `problems` names each thing that is wrong."""

    def __init__(self, problems: Sequence[str], source: Optional[str] = None) -> None:
        self.problems = list(problems)
        self.source = source
        listed = self.problems[:_MAX_LISTED_PROBLEMS]
        text = "; ".join(listed)
        if len(self.problems) > len(listed):
            text += f"; ... and {len(self.problems) - len(listed)} more"
        prefix = f"invalid scenario {source}" if source else "invalid scenario"
        super().__init__(f"{prefix}: {text}")

    def __reduce__(self):
        # Rebuilt from its fields, not from the formatted message (worker processes send errors back pickled).
        return type(self), (self.problems, self.source)
