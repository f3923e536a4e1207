"""Read the stamp of a serialized message without deserializing it.

Every stamped common_interfaces message starts with `std_msgs/Header` (and
`rosgraph_msgs/Clock` with its `builtin_interfaces/Time`), so in CDR the stamp is the
int32 sec + uint32 nanosec right after the 4-byte encapsulation header. Reading 8 bytes
lets the recorder store the sim time as the MCAP publish time at no cost.
"""

import json
import struct

from curla_trainer.bag.msgdef import field_types, message_definition, split_type_name

_STAMP_TYPES = (('std_msgs', 'Header'), ('builtin_interfaces', 'Time'))


def leads_with_stamp(type_name: str, share_dirs=None) -> bool:
    """True when the first field of the type is a Header or a Time (the stamp is at byte 4)."""
    pkg, _ = split_type_name(type_name)
    text = message_definition(type_name, share_dirs).split('=' * 80, 1)[0]
    fields = _first_field(text, pkg)
    return fields in _STAMP_TYPES


def _first_field(text: str, pkg: str):
    for raw in text.splitlines():
        line = raw.split('#', 1)[0].strip()
        if line:
            found = field_types(line, pkg)
            return found[0] if found else None
    return None


def leading_stamp_ns(data: bytes) -> int:
    """Nanoseconds of the stamp at the start of a CDR message (see `leads_with_stamp`)."""
    if len(data) < 12:
        raise ValueError(f'{len(data)} bytes is too short for a stamped CDR message')
    endian = '<' if data[1] & 1 else '>'
    sec, nanosec = struct.unpack_from(endian + 'iI', data, 4)
    return sec * 1_000_000_000 + nanosec


def episode_summary(text) -> tuple[int, dict] | None:
    """(key, summary) of one `/trainer/episode` JSON, or None when it is not one.

    The key is the sim's episode id of the states the summary describes (`sim_episode`),
    the id status and reward messages carry, so summaries and bag episodes pair up even
    when the trainer restarted an episode (the sim then counts one more than the trainer).
    Older summaries without it fall back to the trainer's `episode`.
    """
    try:
        data = json.loads(text)
    except (json.JSONDecodeError, TypeError):
        return None
    if not isinstance(data, dict) or 'episode' not in data:
        return None
    return int(data.get('sim_episode', data['episode'])), data


def joint_state_values(data: bytes) -> tuple[int, dict[str, float]]:
    """(stamp ns, name -> position) of a serialized sensor_msgs/JointState.

    A direct CDR read, several times faster than a schema-driven decoder (docs/bag.md,
    "Measured"): the analysis of a long run reads two of these per step. Alignment is
    relative to the end of the 4-byte encapsulation header, as XCDR1 specifies.
    """
    endian = '<' if data[1] & 1 else '>'
    u32 = struct.Struct(endian + 'I')
    sec, nanosec = struct.unpack_from(endian + 'iI', data, 4)
    pos = 12
    (n,) = u32.unpack_from(data, pos)           # frame_id
    pos += 4 + n
    pos += -(pos - 4) % 4
    (count,) = u32.unpack_from(data, pos)       # name[]
    pos += 4
    names = []
    for _ in range(count):
        pos += -(pos - 4) % 4
        (n,) = u32.unpack_from(data, pos)
        names.append(data[pos + 4:pos + 3 + n].decode())
        pos += 4 + n
    pos += -(pos - 4) % 4
    (count,) = u32.unpack_from(data, pos)       # position[]
    pos += 4
    pos += -(pos - 4) % 8
    values = struct.unpack_from(f'{endian}{count}d', data, pos)
    return sec * 1_000_000_000 + nanosec, dict(zip(names, values, strict=False))
