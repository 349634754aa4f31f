<mujoco model="pusher">
    <!-- A rigid cylindrical pusher: no fingers, no actuation. Mounted on the arm's flange, axis along -z of the hand. -->
    <worldbody>
        <body name="pusher_body" pos="0 0 0">
            <site name="ft_frame" pos="0 0 0" size="0.01" rgba="1 0 0 1" type="sphere" group="1"/>
            <inertial pos="0 0 0.06" mass="0.2" diaginertia="2e-4 2e-4 2e-5"/>
            <geom name="pusher_mount_vis" type="cylinder" pos="0 0 0.01" size="0.03 0.01" contype="0" conaffinity="0" group="1" rgba="0.15 0.15 0.15 1"/>
            <geom name="pusher_rod_vis" type="cylinder" pos="0 0 0.08" size="0.015 0.06" contype="0" conaffinity="0" group="1" rgba="0.15 0.15 0.15 1"/>
            <geom name="pusher_rod" type="cylinder" pos="0 0 0.08" size="0.015 0.06" group="0" rgba="0.15 0.15 0.15 1" friction="0.3 0.005 0.0001" solref="0.01 1"/>
            <body name="eef" pos="0 0 0.14">
                <site name="grip_site" pos="0 0 0" size="0.005" rgba="1 0 0 0" type="sphere" group="1"/>
                <site name="grip_site_cylinder" pos="0 0 0" size="0.005 10" rgba="0 1 0 0" type="cylinder" group="1"/>
                <site name="ee_x" pos="0.1 0 0" size="0.005 .1" quat="0.707105 0 0.707108 0" rgba="1 0 0 0" type="cylinder" group="1"/>
                <site name="ee_y" pos="0 0.1 0" size="0.005 .1" quat="0.707105 0.707108 0 0" rgba="0 1 0 0" type="cylinder" group="1"/>
                <site name="ee_z" pos="0 0 0.1" size="0.005 .1" quat="1 0 0 0" rgba="0 0 1 0" type="cylinder" group="1"/>
            </body>
        </body>
    </worldbody>
    <sensor>
        <force name="force_ee" site="ft_frame"/>
        <torque name="torque_ee" site="ft_frame"/>
    </sensor>
</mujoco>
