"""spfinger.drivers: CANopen CiA 402 drivers for the finger's MC3001 drives and motor units.

Knows CANopen and motor units, no kinematics.
"""
