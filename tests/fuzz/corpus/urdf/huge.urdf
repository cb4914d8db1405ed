<robot name="r">
<link name="base"/>
<link name="l0"><inertial><mass value="1"/><inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="j0" type="revolute"><parent link="base"/><child link="l0"/><axis xyz="0 0 1"/><limit lower="-1e308" upper="1e308" effort="1e308" velocity="1e308"/></joint>
</robot>
