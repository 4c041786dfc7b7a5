"""The ROS adapters: the interfaces table (:mod:`.interfaces`, plain data), what every node shares
(:mod:`.block_node`) and the three controller nodes. The plant / hardware bridge node lives in the
``plant_node`` package, on top of this layer.
"""
