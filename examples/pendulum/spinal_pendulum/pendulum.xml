<!-- A one-joint pendulum on a direct-drive motor: a 0.3 m rod with a 0.2 kg bob, hanging at angle 0.
     The motor's constants (what the emulated ODrive turns current into) are the custom numerics. -->
<mujoco model="pendulum">
  <option timestep="0.001" gravity="0 0 -9.81" integrator="implicitfast"/>
  <custom>
    <numeric name="motor_torque_constant_nm_per_a" data="0.0827"/>
    <numeric name="current_limit_a" data="10"/>
  </custom>
  <worldbody>
    <body name="arm" pos="0 0 1">
      <joint name="hinge" type="hinge" axis="0 1 0" damping="0.01" armature="0.0005"/>
      <geom name="rod" type="capsule" fromto="0 0 0 0 0 -0.3" size="0.01" mass="0.05"/>
      <geom name="bob" type="sphere" pos="0 0 -0.3" size="0.03" mass="0.2"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="axis" joint="hinge" gear="1"/>
  </actuator>
</mujoco>
