"""Real time on real middleware: the controller node, the simulator node and SITL.

Layers: :mod:`.rosmsg` (ROS 2 message types generated from their published definitions),
:mod:`.transport` (the one small middleware interface), :mod:`.cyclone` (Cyclone DDS on
ROS 2's wire conventions), :mod:`.codec` (messages <-> numbers, every input gate),
:mod:`.node` (``roboat node``), :mod:`.simnode` (``roboat sim-node``), :mod:`.sitl`
(``roboat sitl``), :mod:`.record` (ROS 2 bags and the Foxglove live view).
Everything here needs the ``roboat[runtime]`` extra (:mod:`.extra`).
"""
