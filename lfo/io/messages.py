"""lfo's own MCAP channel schemas (protobuf, package ``lfo.v1``), built in code so
that no protoc step is needed.  Each message carries the simulation step it
belongs to; repeated doubles are robot- (or intruder-) major.

=================  =============  ===================================================
topic              message        content
=================  =============  ===================================================
/lfo/controller    Controller     controller in use (index, name), F's choice, e_act: the acting
                                  team's own view of the intruders (x, y)*M that chose and ran it
/lfo/team          Team           true poses (x, y, theta)*N, barrier flags
/lfo/intruders     Intruders      true positions (x, y)*M, modes (0 loiter, 1 attack, 2 retreat)
/lfo/observation   Observation    the imitator's observation: z, observed SI points (x, y)*N
                                  (NaN = dropped), e_hat, observed intruders (x, y)*M
/lfo/attack        AttackEvent    initiated / thwarted / breached / censored
/lfo/episode       Episode        episode boundaries (step at which episode k starts)
=================  =============  ===================================================
"""
from __future__ import annotations

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

SCHEMA_VERSION = "2"  # 2: Controller.e_act (the acting team's own view)

_F = FieldType = descriptor_pb2.FieldDescriptorProto
_FIELDS = {
    "Controller": [("step", _F.TYPE_UINT32, False), ("index", _F.TYPE_UINT32, False),
                   ("name", _F.TYPE_STRING, False), ("expert_choice", _F.TYPE_UINT32, False),
                   ("policy", _F.TYPE_STRING, False), ("e_act", _F.TYPE_DOUBLE, True)],
    "Team": [("step", _F.TYPE_UINT32, False), ("pose", _F.TYPE_DOUBLE, True),
             ("barrier_intervened", _F.TYPE_BOOL, False), ("qp_infeasible", _F.TYPE_BOOL, False)],
    "Intruders": [("step", _F.TYPE_UINT32, False), ("position", _F.TYPE_DOUBLE, True),
                  ("mode", _F.TYPE_UINT32, True)],
    "Observation": [("step", _F.TYPE_UINT32, False), ("z", _F.TYPE_DOUBLE, True),
                    ("e_hat", _F.TYPE_DOUBLE, True)],
    "AttackEvent": [("step", _F.TYPE_UINT32, False), ("attack", _F.TYPE_UINT32, False),
                    ("intruder", _F.TYPE_UINT32, False), ("episode", _F.TYPE_UINT32, False),
                    ("kind", _F.TYPE_STRING, False)],
    "Episode": [("step", _F.TYPE_UINT32, False), ("episode", _F.TYPE_UINT32, False)],
}


def _build():
    fdp = descriptor_pb2.FileDescriptorProto(name="lfo/v1/lfo.proto", package="lfo.v1", syntax="proto3")
    for name, fields in _FIELDS.items():
        msg = fdp.message_type.add(name=name)
        for number, (fname, ftype, repeated) in enumerate(fields, start=1):
            msg.field.add(name=fname, number=number, type=ftype,
                          label=_F.LABEL_REPEATED if repeated else _F.LABEL_OPTIONAL)
    pool = descriptor_pool.DescriptorPool()
    fd = pool.Add(fdp)
    return {name: message_factory.GetMessageClass(pool.FindMessageTypeByName(f"lfo.v1.{name}"))
            for name in _FIELDS}, fd


_CLASSES, FILE_DESCRIPTOR = _build()
Controller = _CLASSES["Controller"]
Team = _CLASSES["Team"]
Intruders = _CLASSES["Intruders"]
Observation = _CLASSES["Observation"]
AttackEvent = _CLASSES["AttackEvent"]
Episode = _CLASSES["Episode"]

#: message -> its fields, (name, protobuf type, repeated) in field-number order from 1
FIELDS = _FIELDS

TOPICS = {"/lfo/controller": Controller, "/lfo/team": Team, "/lfo/intruders": Intruders,
          "/lfo/observation": Observation, "/lfo/attack": AttackEvent, "/lfo/episode": Episode}
