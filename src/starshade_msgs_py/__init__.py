"""The project's vocabulary, importable without ROS: dataclasses (`types`), time (`stamps`), topic
names, node names and QoS (`topics`), parameter specs (`params`, `shell`), the thruster layout
(`spacecraft`), message decoding (`decode`), diagnostic kinds (`diagnostics`), the requirements
(`requirements`), the cores' interfaces (`interfaces`, `plugins`) and JSON output (`jsonio`)."""
