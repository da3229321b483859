"""A small CNN gate detector trained on SITL-rendered frames (seed 000, Tables 1-2).

:mod:`.dataset` renders labelled frames with the SITL's own RGB camera, :mod:`.model` is the
network (a CenterNet-style heat map with box sizes and corner offsets at three strides),
:mod:`.train` fits it on one CPU thread, :mod:`.metrics` scores detections (COCO-style mAP).
The autopilot-side inference wrapper is :mod:`autopilot.perception.cnn_detector`.
"""
