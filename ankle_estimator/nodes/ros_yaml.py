"""ROS 2 parameter YAML files read as ROS reads them (no rclpy), for ``ankle_replay --params-file``.

A node gets its ``--params-file`` through rcl_yaml_param_parser, whose typing of plain scalars
differs from PyYAML's YAML 1.1 rules: ``5e-4`` is a float to ROS and a string to PyYAML,
``0x10`` an integer (16) to both, ``08`` a float (8.0) to ROS. :func:`load_ros_yaml` types every
plain (unquoted) scalar as rcl does: a bool word (``true``, ``yes``, ``on``, ``Y``, ... in the
cases rcl lists), else a C ``strtol`` integer (base prefixes, int64), else a C ``strtod`` double
(``.nan``, ``.inf``, ``inf``, ``nan``, exponents, hex floats; out of range = not a double), else
a string. Quoted scalars are strings.
"""
import math
import re
import sys

import yaml

_TRUE = ('Y', 'y', 'yes', 'Yes', 'YES', 'true', 'True', 'TRUE', 'on', 'On', 'ON')
_FALSE = ('N', 'n', 'no', 'No', 'NO', 'false', 'False', 'FALSE', 'off', 'Off', 'OFF')
_SPECIAL = {'.nan': math.nan, '.NaN': math.nan, '.NAN': math.nan}
_SPECIAL.update({f'{sign}.{inf}': (-math.inf if sign == '-' else math.inf)
                 for sign in ('', '+', '-') for inf in ('inf', 'Inf', 'INF')})
_SPACE = '[ \t\n\v\f\r]*'
_INT = re.compile(_SPACE + r'([+-]?)(0[xX][0-9a-fA-F]+|0[0-7]*|[1-9][0-9]*)')
_FLOAT = re.compile(_SPACE + r'[+-]?((\d+\.?\d*|\.\d+)([eE][+-]?\d+)?|inf(inity)?|nan)',
                    re.IGNORECASE)
_HEX_FLOAT = re.compile(_SPACE + r'[+-]?0[xX]([0-9a-fA-F]+\.?[0-9a-fA-F]*|\.[0-9a-fA-F]+)'
                        r'([pP][+-]?\d+)?')
_INT64 = (-2**63, 2**63 - 1)


def ros_scalar(text: str):
    """The value rcl_yaml_param_parser makes of the plain scalar ``text``."""
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    m = _INT.fullmatch(text)
    if m:
        digits = m.group(2)
        base = 16 if digits[:2] in ('0x', '0X') else (8 if digits.startswith('0') else 10)
        value = int(digits, base) * (-1 if m.group(1) == '-' else 1)
        if _INT64[0] <= value <= _INT64[1]:
            return value
    if text in _SPECIAL:
        return _SPECIAL[text]
    if _FLOAT.fullmatch(text) or _HEX_FLOAT.fullmatch(text):
        stripped = text.strip()
        value = float.fromhex(stripped) if 'x' in stripped.lower() else float(stripped)
        if (math.isinf(value) and 'inf' not in stripped.lower()) or \
                (abs(value) < sys.float_info.min and re.search('[1-9]', _mantissa(stripped))):
            return text                          # strtod: ERANGE (overflow, underflow)
        return value
    return text


def _mantissa(text: str) -> str:
    """The digits before the exponent of a decimal or hex float."""
    return re.split('[pP]', text)[0] if 'x' in text.lower() else re.split('[eE]', text)[0]


def _value(node):
    if isinstance(node, yaml.MappingNode):
        return {k.value: _value(v) for k, v in node.value}     # keys are names: strings
    if isinstance(node, yaml.SequenceNode):
        return [_value(item) for item in node.value]
    return ros_scalar(node.value) if node.style is None else node.value


def load_ros_yaml(text: str):
    """``text`` parsed as a ROS 2 parameter file (see the module doc); raises yaml.YAMLError."""
    node = yaml.compose(text, Loader=yaml.SafeLoader)
    return None if node is None else _value(node)
