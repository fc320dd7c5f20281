"""hand stage: the Franka-style parallel-jaw hand (models/franka_hand/).

geometry (dimensions, masses), mjcf / pad_mesh (the generated MJCF and pad), attach (attach_hand,
HandHandles, HandIds), control (hand_control, HandGains, HandInertia, freeze_fingers), target and
trajectory (HandTarget and the protocol's motions), sensing (finger_contacts), rotations.
"""
