"""Teachers: the Teacher protocol, the rule-based expert (offline default) and baselines."""

from telldrive.teachers.base import Teacher
from telldrive.teachers.baselines import RandomPolicy
from telldrive.teachers.rule import RuleTeacher

__all__ = ["RandomPolicy", "RuleTeacher", "Teacher"]
