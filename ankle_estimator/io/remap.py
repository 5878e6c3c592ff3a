"""Topic remapping for the bag tools (``ankle_replay``, ``ankle_eval``, ``ankle_record``):
``--remap FROM:=TO`` (or ``-r``), as the nodes' ``-r``.

One side of a rule is a contract topic (``/imu``, ``/grf``, ..., relative names allowed), the
other the name the user's bag or system has: ``--remap /prosthesis/imu:=/imu`` (as ``ros2 bag
play --remap``: the bag's ``/prosthesis/imu`` is read as ``/imu``) and ``--remap
/imu:=/prosthesis/imu`` (as a node's ``-r``) say the same. The result maps each remapped contract
topic to its name in the bag or on the graph.
"""
import argparse
from typing import Dict, Iterable

from ankle_estimator import contract as c

CONTRACT_TOPICS = c.SENSOR_TOPICS + c.TRUTH_TOPICS
HELP = ('read/record a contract topic under another name, e.g. /prosthesis/imu:=/imu (one side a '
        'contract topic: ' + ', '.join(CONTRACT_TOPICS) + '); repeatable')


def add_remap_argument(parser: argparse.ArgumentParser) -> None:
    """``-r/--remap FROM:=TO`` (repeatable) on ``parser``; read it with :func:`parse_remaps`."""
    parser.add_argument('-r', '--remap', action='append', default=[], metavar='FROM:=TO',
                        help=HELP)


def _absolute(name: str) -> str:
    return '/' + name.strip().lstrip('/')


def parse_remaps(rules: Iterable[str]) -> Dict[str, str]:
    """{contract topic: the user's topic name} from ``FROM:=TO`` rules; ValueError (one line)
    for a malformed rule, one without exactly one contract topic, or a topic remapped twice."""
    out: Dict[str, str] = {}
    for rule in rules:
        parts = rule.split(':=')
        if len(parts) != 2 or not parts[0].strip('/ ') or not parts[1].strip('/ '):
            raise ValueError(f'--remap {rule!r}: expected FROM:=TO, e.g. /prosthesis/imu:=/imu')
        a, b = (_absolute(p) for p in parts)
        if (a in CONTRACT_TOPICS) == (b in CONTRACT_TOPICS):
            raise ValueError(f'--remap {rule}: exactly one side must be a contract topic ('
                             + ', '.join(CONTRACT_TOPICS) + ')')
        topic, theirs = (a, b) if a in CONTRACT_TOPICS else (b, a)
        if topic in out and out[topic] != theirs:
            raise ValueError(f'--remap {rule}: {topic} is remapped to {out[topic]} already')
        out[topic] = theirs
    return out
