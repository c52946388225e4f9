"""Encodes and decodes Piper CAN frames with the vendor's PyPI piper_sdk (0.6.2), for the Rust codec's
interoperability test (hw/tests/piper_sdk_interop.rs). Reads cases as JSON on stdin, writes results as
JSON on stdout. No bus is opened: the SDK's parser is called directly."""
import json
import sys

import can
from piper_sdk.piper_msgs.msg_v2 import (ArmMsgGripperCtrl, ArmMsgJointCtrl, ArmMsgMotionCtrl_1,
                                         ArmMsgMotionCtrl_2, ArmMsgMotorEnableDisableConfig, ArmMsgType,
                                         PiperMessage)
from piper_sdk.protocol.protocol_v2 import C_PiperParserV2

P = C_PiperParserV2()


def encode_one(msg):
    tx = can.Message()
    if not P.EncodeMessage(msg, tx):
        raise ValueError(f"the SDK could not encode {msg}")
    return [tx.arbitration_id, bytes(tx.data).hex()]


def encode(case):
    k = case["kind"]
    if k == "joint":
        jc = ArmMsgJointCtrl(*case["raw"])
        kinds = ["PiperMsgJointCtrl_12", "PiperMsgJointCtrl_34", "PiperMsgJointCtrl_56"]
        return [encode_one(PiperMessage(type_=getattr(ArmMsgType, t), arm_joint_ctrl=jc)) for t in kinds]
    if k == "gripper":
        g = ArmMsgGripperCtrl(case["stroke"], case["effort"], case["code"], case["zero"])
        return [encode_one(PiperMessage(type_=ArmMsgType.PiperMsgGripperCtrl, arm_gripper_ctrl=g))]
    if k == "mode":
        m = ArmMsgMotionCtrl_2(case["ctrl"], case["move"], case["speed"], case["mit"])
        return [encode_one(PiperMessage(type_=ArmMsgType.PiperMsgMotionCtrl_2, arm_motion_ctrl_2=m))]
    if k == "enable":
        e = ArmMsgMotorEnableDisableConfig(case["motor"], case["flag"])
        return [encode_one(PiperMessage(type_=ArmMsgType.PiperMsgMotorEnableDisableConfig, arm_motor_enable=e))]
    if k == "estop":
        m = ArmMsgMotionCtrl_1(case["code"], 0, 0)
        return [encode_one(PiperMessage(type_=ArmMsgType.PiperMsgMotionCtrl_1, arm_motion_ctrl_1=m))]
    raise ValueError(k)


def decode(frame):
    fid, data = frame["id"], bytes.fromhex(frame["data"])
    m = PiperMessage()
    if not P.DecodeMessage(can.Message(arbitration_id=fid, data=data, is_extended_id=False), m):
        return None
    if 0x2A5 <= fid <= 0x2A7:
        j = m.arm_joint_feedback
        pair = fid - 0x2A5
        return [getattr(j, f"joint_{2 * pair + 1}"), getattr(j, f"joint_{2 * pair + 2}")]
    if fid == 0x2A8:
        g = m.gripper_feedback
        return [g.grippers_angle, g.grippers_effort, g.status_code]
    if 0x251 <= fid <= 0x256:
        h = getattr(m, f"arm_high_spd_feedback_{fid - 0x250}")
        return [h.motor_speed, h.current, h.pos]
    if 0x261 <= fid <= 0x266:
        l = getattr(m, f"arm_low_spd_feedback_{fid - 0x260}")
        return [l.vol, l.foc_temp, l.motor_temp, l.foc_status_code, l.bus_current]
    if fid == 0x2A1:
        s = m.arm_status_msgs
        return [int(s.ctrl_mode), int(s.arm_status), int(s.mode_feed), int(s.teach_status),
                int(s.motion_status), int(s.trajectory_num), int(s.err_code)]
    return None


cases = json.load(sys.stdin)
json.dump({"encode": [encode(c) for c in cases["encode"]], "decode": [decode(f) for f in cases["decode"]]},
          sys.stdout)
