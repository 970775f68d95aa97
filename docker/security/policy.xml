<?xml version="1.0" encoding="UTF-8"?>
<!-- SROS2 access-control policy of the formation graph (docker/README.md, "Security").
     One enclave per node, /starshade/<node name>. Each node may publish only the topics it owns
     and subscribe only to what it consumes (the wiring of the README's topic table); every topic is
     encrypted (governance from `ros2 security create_keystore`). The tools enclave may read
     everything and publish nothing of the loop: a compromised or buggy tools container cannot
     command the thrusters. Apply with docker/security/make_keystore.sh. -->
<policy version="0.2.0">
  <enclaves>
    <enclave path="/starshade/starshade_env">
      <profiles>
        <profile ns="/" node="starshade_env">
          <topics publish="ALLOW">
            <topic>/clock</topic>
            <topic>/diagnostics</topic>
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
            <topic>/truth/attitude</topic>
            <topic>/truth/relative</topic>
            <topic>/truth/relative_accel</topic>
            <topic>/truth/telescope</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
            <topic>/diagnostics</topic>
            <topic>/gnc/thruster_cmd</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~describe_parameters</service>
            <service>~get_parameter_types</service>
            <service>~get_parameters</service>
            <service>~list_parameters</service>
            <service>~set_parameters</service>
            <service>~set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/starshade/shear_sensor">
      <profiles>
        <profile ns="/" node="shear_sensor">
          <topics publish="ALLOW">
            <topic>/diagnostics</topic>
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
            <topic>/sensors/shear</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
            <topic>/parameter_events</topic>
            <topic>/truth/relative</topic>
            <topic>/truth/relative_accel</topic>
          </topics>
          <services reply="ALLOW">
            <service>~describe_parameters</service>
            <service>~get_parameter_types</service>
            <service>~get_parameters</service>
            <service>~list_parameters</service>
            <service>~set_parameters</service>
            <service>~set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/starshade/range_sensor">
      <profiles>
        <profile ns="/" node="range_sensor">
          <topics publish="ALLOW">
            <topic>/diagnostics</topic>
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
            <topic>/sensors/range</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
            <topic>/parameter_events</topic>
            <topic>/truth/relative</topic>
            <topic>/truth/relative_accel</topic>
          </topics>
          <services reply="ALLOW">
            <service>~describe_parameters</service>
            <service>~get_parameter_types</service>
            <service>~get_parameters</service>
            <service>~list_parameters</service>
            <service>~set_parameters</service>
            <service>~set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/starshade/attitude_sensor">
      <profiles>
        <profile ns="/" node="attitude_sensor">
          <topics publish="ALLOW">
            <topic>/diagnostics</topic>
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
            <topic>/sensors/attitude</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
            <topic>/parameter_events</topic>
            <topic>/truth/attitude</topic>
          </topics>
          <services reply="ALLOW">
            <service>~describe_parameters</service>
            <service>~get_parameter_types</service>
            <service>~get_parameters</service>
            <service>~list_parameters</service>
            <service>~set_parameters</service>
            <service>~set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/starshade/estimator">
      <profiles>
        <profile ns="/" node="estimator">
          <topics publish="ALLOW">
            <topic>/diagnostics</topic>
            <topic>/gnc/accel_estimate</topic>
            <topic>/gnc/estimate</topic>
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
            <topic>/gnc/delta_v_cmd</topic>
            <topic>/parameter_events</topic>
            <topic>/sensors/range</topic>
            <topic>/sensors/shear</topic>
          </topics>
          <services reply="ALLOW">
            <service>~describe_parameters</service>
            <service>~get_parameter_types</service>
            <service>~get_parameters</service>
            <service>~list_parameters</service>
            <service>~set_parameters</service>
            <service>~set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/starshade/deadband_controller">
      <profiles>
        <profile ns="/" node="deadband_controller">
          <topics publish="ALLOW">
            <topic>/diagnostics</topic>
            <topic>/gnc/delta_v_cmd</topic>
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
            <topic>/gnc/accel_estimate</topic>
            <topic>/gnc/estimate</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~describe_parameters</service>
            <service>~get_parameter_types</service>
            <service>~get_parameters</service>
            <service>~list_parameters</service>
            <service>~set_parameters</service>
            <service>~set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/starshade/thrust_allocator">
      <profiles>
        <profile ns="/" node="thrust_allocator">
          <topics publish="ALLOW">
            <topic>/diagnostics</topic>
            <topic>/gnc/thruster_cmd</topic>
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
            <topic>/gnc/delta_v_cmd</topic>
            <topic>/parameter_events</topic>
            <topic>/sensors/attitude</topic>
          </topics>
          <services reply="ALLOW">
            <service>~describe_parameters</service>
            <service>~get_parameter_types</service>
            <service>~get_parameters</service>
            <service>~list_parameters</service>
            <service>~set_parameters</service>
            <service>~set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/starshade/recorder">
      <profiles>
        <profile ns="/" node="recorder">
          <topics publish="ALLOW">
            <topic>/diagnostics</topic>
            <topic>/parameter_events</topic>
            <topic>/rosout</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/*</topic>
            <topic>/clock</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~describe_parameters</service>
            <service>~get_parameter_types</service>
            <service>~get_parameters</service>
            <service>~list_parameters</service>
            <service>~set_parameters</service>
            <service>~set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/starshade/tools">
      <profiles>
        <profile ns="/" node="*">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/*</topic>
          </topics>
          <services request="ALLOW">
            <service>/*</service>
          </services>
        </profile>
      </profiles>
    </enclave>
  </enclaves>
</policy>
