"""Teachers: the Teacher protocol, the rule-based expert (offline default) and baselines.

The LLM teacher's Decision Engine lives here too, imported from its modules (``engine``,
``prompt``, ``parse``, ``backends``, ``cache``, ``reflection``, ``config``, ``metrics``), so that
``import telldrive.teachers`` stays light; the teacher service serves it.
"""

from telldrive.teachers.base import Teacher
from telldrive.teachers.baselines import RandomPolicy
from telldrive.teachers.rule import RuleTeacher

__all__ = ["RandomPolicy", "RuleTeacher", "Teacher"]
