# The Mixamo rig (names often prefixed "mixamorig:"), Hips at the root, three spine joints.
name: mixamo
joints:
  pelvis: Hips
  spine: Spine1
  chest: Spine2
  neck: Neck
  head: Head
  head_top: HeadTop_End
  collar_l: LeftShoulder
  shoulder_l: LeftArm
  elbow_l: LeftForeArm
  wrist_l: LeftHand
  hip_l: LeftUpLeg
  knee_l: LeftLeg
  ankle_l: LeftFoot
  toe_l: LeftToeBase
  collar_r: RightShoulder
  shoulder_r: RightArm
  elbow_r: RightForeArm
  wrist_r: RightHand
  hip_r: RightUpLeg
  knee_r: RightLeg
  ankle_r: RightFoot
  toe_r: RightToeBase
