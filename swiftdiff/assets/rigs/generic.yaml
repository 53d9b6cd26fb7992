# Rigs named anatomically, as many game and animation exporters do: Hips / Spine / Chest / Neck /
# Head, Shoulder (the clavicle) / UpperArm / LowerArm / Hand, UpperLeg / LowerLeg / Foot / Toes,
# with the side spelled Left/Right, L/R, _L/_R or _l/_r.
name: generic
joints:
  pelvis: Hips
  spine: Spine
  chest: Chest
  neck: Neck
  head: Head
  collar_l: Shoulder_L
  shoulder_l: UpperArm_L
  elbow_l: LowerArm_L
  wrist_l: Hand_L
  hip_l: UpperLeg_L
  knee_l: LowerLeg_L
  ankle_l: Foot_L
  toe_l: Toes_L
  collar_r: Shoulder_R
  shoulder_r: UpperArm_R
  elbow_r: LowerArm_R
  wrist_r: Hand_R
  hip_r: UpperLeg_R
  knee_r: LowerLeg_R
  ankle_r: Foot_R
  toe_r: Toes_R
