"""coto's one configuration path, pure Python (no ROS, no other coto package).

* :mod:`coto_config.options` - ``option(default, description, unit=, low=, high=, choices=, runtime=)`` for the
  fields of a component's configuration dataclass, their checks, and the command-line flags built from them.
* :mod:`coto_config.loading` - :func:`~coto_config.loading.load_dataclass`: defaults, a base, a YAML document
  (flat, a section, or a ROS 2 params file) and ``key=value`` overrides, converted and checked field by field;
  :func:`~coto_config.loading.parse_overrides`, the one ``key=value`` parser.

Every other coto package may import it: the cores to state their settings, the nodes to declare them as ROS
parameters (``coto_ros.parameters``), the ``coto`` command to derive its flags.
"""
