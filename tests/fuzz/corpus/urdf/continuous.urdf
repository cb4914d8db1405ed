<robot name="r">
<link name="base"/>
<link name="l0"><inertial><mass value="1"/><inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="j0" type="continuous"><parent link="base"/><child link="l0"/><axis xyz="0 0 1"/><limit effort="3" velocity="1"/></joint>
<link name="l1"><inertial><mass value="1"/><inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="j1" type="fixed"><parent link="l0"/><child link="l1"/><axis xyz="0 0 1"/></joint>
</robot>
