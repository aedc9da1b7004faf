"""Grasp welds for scripted demonstrations: weld an object to the hand at the pose it has *now*.

The ratchet scene models the grasp as the weld equality `grasp` (palm -> ratchet), inactive at the start;
a demonstrator closes the fingers and then calls `activate_weld` so the object keeps its current in-hand
pose (no jump). The drill scene has no weld: `build_model_with_weld` compiles a scene with one added
(inactive) weld between two named bodies. Host side, C MuJoCo (`mujoco.MjModel` / `mujoco.MjData`).

Weld data layout (as `atgjax.sim.worlds` uses it): `eq_data[eq, 3:6]` is body2's position in body1's frame,
`eq_data[eq, 6:10]` its orientation (w, x, y, z), `eq_data[eq, 10]` the torque scale.
"""

from __future__ import annotations

import numpy as np

from atgjax.sim.scenes import name_id, scene_path


def body_relpose(model, data, body1: str, body2: str) -> tuple[np.ndarray, np.ndarray]:
    """Pose of body2 in body1's frame: (pos (3,) metres, quat (4,) w-x-y-z), from `data.xpos / xquat`."""
    import mujoco

    b1, b2 = name_id(model, "body", body1), name_id(model, "body", body2)
    r1 = np.asarray(data.xmat[b1]).reshape(3, 3)
    pos = r1.T @ (np.asarray(data.xpos[b2]) - np.asarray(data.xpos[b1]))
    q1_inv = np.zeros(4)
    mujoco.mju_negQuat(q1_inv, np.asarray(data.xquat[b1], np.float64))
    quat = np.zeros(4)
    mujoco.mju_mulQuat(quat, q1_inv, np.asarray(data.xquat[b2], np.float64))
    return pos, quat / np.linalg.norm(quat)


def activate_weld(model, data, name: str = "grasp") -> np.ndarray:
    """Activate weld `name` at the current relative pose of its two bodies (changes `model.eq_data[eq]` and
    `data.eq_active[eq]`; use a model copy per demonstration if others share it).

    Returns:
      The weld's new eq_data row.

    Raises:
      ValueError: no such equality, or it is not a body-body weld.
    """
    import mujoco

    eq = name_id(model, "equality", name)
    if int(model.eq_type[eq]) != int(mujoco.mjtEq.mjEQ_WELD) or int(model.eq_objtype[eq]) != int(mujoco.mjtObj.mjOBJ_BODY):
        raise ValueError(f"name: equality {name!r} is not a body-body weld")
    b1 = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.eq_obj1id[eq]))
    b2 = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.eq_obj2id[eq]))
    pos, quat = body_relpose(model, data, b1, b2)
    model.eq_data[eq, 0:3] = 0.0
    model.eq_data[eq, 3:6] = pos
    model.eq_data[eq, 6:10] = quat
    model.eq_data[eq, 10] = 1.0
    data.eq_active[eq] = 1
    return np.array(model.eq_data[eq])


def deactivate_weld(model, data, name: str = "grasp") -> None:
    """Release weld `name` (`data.eq_active[eq] = 0`)."""
    data.eq_active[name_id(model, "equality", name)] = 0


def build_model_with_weld(scene: str, body1: str, body2: str, name: str = "grasp"):
    """Compile scene `scene` (see `atgjax.sim.build_model`) with an added inactive weld `name` body1 -> body2.

    Raises:
      ValueError: unknown scene, missing body, or the scene already has an equality called `name`.
    """
    import mujoco

    spec = mujoco.MjSpec.from_file(str(scene_path(scene)))
    if any(e.name == name for e in spec.equalities):
        raise ValueError(f"name: scene {scene!r} already has an equality {name!r}")
    for b in (body1, body2):
        if spec.body(b) is None:
            raise ValueError(f"body {b!r}: not in scene {scene!r}")
    spec.add_equality(name=name, type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_BODY, name1=body1,
                      name2=body2, active=False, solref=[0.01, 1.0])
    return spec.compile()


__all__ = ["activate_weld", "body_relpose", "build_model_with_weld", "deactivate_weld"]
