"""The ROS 2 nodes: thin layers converting messages for the ROS-free core and holding ROS state.

Every node is one class in its own module with a ``main`` console script;
`interface` names the topics and their QoS, `conversions` the message
checks, `runtime` the parameters, diagnostics and the spin loop, `stamps`
the exact-stamp matching of samples.
"""
