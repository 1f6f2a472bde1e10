"""The Foxglove layout of an episode file (docs/pipeline.md: Watching an episode in Foxglove),
for the library it was recorded with: the shipped ``foxglove/episode_layout.json`` is the
default library's (tested); for another library write your own:

    python -m lfo.io.foxglove [--params params.yaml] > my_layout.json
"""
from __future__ import annotations

import json
import sys

#: the layout, but for the legend of F's choice (recorded as an index into the library)
_LAYOUT = r'''{
  "configById": {
    "3D!lfo-scene": {
      "cameraState": {
        "perspective": false,
        "distance": 4.0,
        "phi": 0.0,
        "thetaOffset": 0.0,
        "targetOffset": [
          0,
          0,
          0
        ],
        "target": [
          0,
          0,
          0
        ],
        "targetOrientation": [
          0,
          0,
          0,
          1
        ],
        "fovy": 45,
        "near": 0.01,
        "far": 5000
      },
      "followMode": "follow-none",
      "followTf": "arena",
      "scene": {
        "enableStats": false,
        "labelScaleFactor": 1
      },
      "transforms": {},
      "topics": {
        "/arena": {
          "visible": true
        },
        "/scene": {
          "visible": true
        },
        "/defenders": {
          "visible": false
        }
      },
      "layers": {},
      "publish": {
        "type": "point"
      },
      "imageMode": {}
    },
    "StateTransitions!lfo-controller": {
      "paths": [
        {
          "value": "/lfo/controller.name",
          "timestampMethod": "receiveTime",
          "label": "controller in use"
        },
        {
          "value": "/lfo/controller.expert_choice",
          "timestampMethod": "receiveTime",
          "label": "{legend}"
        },
        {
          "value": "/lfo/episode.episode",
          "timestampMethod": "receiveTime",
          "label": "episode"
        }
      ],
      "isSynced": true
    },
    "StateTransitions!lfo-attacks": {
      "paths": [
        {
          "value": "/lfo/attack.kind",
          "timestampMethod": "receiveTime",
          "label": "attack event"
        },
        {
          "value": "/lfo/intruders.mode[0]",
          "timestampMethod": "receiveTime",
          "label": "intruder 0 mode (0 loiter, 1 attack, 2 retreat)"
        },
        {
          "value": "/lfo/intruders.mode[1]",
          "timestampMethod": "receiveTime",
          "label": "intruder 1 mode (0 loiter, 1 attack, 2 retreat)"
        },
        {
          "value": "/lfo/intruders.mode[2]",
          "timestampMethod": "receiveTime",
          "label": "intruder 2 mode (0 loiter, 1 attack, 2 retreat)"
        }
      ],
      "isSynced": true
    },
    "RawMessages!lfo-attack": {
      "topicPath": "/lfo/attack",
      "diffEnabled": false,
      "diffMethod": "custom",
      "diffTopicPath": "",
      "showFullMessageForDiff": false,
      "expansion": "all"
    }
  },
  "globalVariables": {},
  "userNodes": {},
  "playbackConfig": {
    "speed": 1
  },
  "layout": {
    "direction": "row",
    "first": "3D!lfo-scene",
    "second": {
      "direction": "column",
      "first": "StateTransitions!lfo-controller",
      "second": {
        "direction": "column",
        "first": "StateTransitions!lfo-attacks",
        "second": "RawMessages!lfo-attack",
        "splitPercentage": 60
      },
      "splitPercentage": 40
    },
    "splitPercentage": 55
  }
}
'''


def episode_layout(controllers: tuple) -> str:
    """The layout's JSON text; ``controllers``: the library's names in index order."""
    legend = "F's choice (index: " + ", ".join(f"{j} {name}" for j, name in enumerate(controllers)) + ")"
    layout = json.loads(_LAYOUT.replace("{legend}", legend))
    return json.dumps(layout, indent=2) + "\n"


def main(argv: list[str] | None = None) -> int:
    import argparse

    from .. import config
    from ..world.controllers import names
    ap = argparse.ArgumentParser(prog="python -m lfo.io.foxglove", description=__doc__.splitlines()[0])
    ap.add_argument("--params", default="params.yaml", help="parameter file (its controllers.library)")
    args = ap.parse_args(argv)
    sys.stdout.write(episode_layout(names(config.load(args.params))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
