<robot name="t">
 <link name="base"><collision><geometry><box size="0.1 0.1 0.02"/></geometry></collision></link>
 <link name="a"><collision><origin xyz="0 0 0.02"/><geometry><capsule radius="0.01" length="0.04"/></geometry></collision></link>
 <link name="b"/>
 <link name="c"/>
 <joint name="j1" type="revolute"><parent link="base"/><child link="a"/><origin xyz="0.05 0 0" rpy="0.1 0.2 0.3"/><axis xyz="0 1 1"/><limit lower="-1" upper="1.5"/></joint>
 <joint name="j2" type="revolute"><parent link="a"/><child link="b"/><origin xyz="0 0 0.04"/><axis xyz="1 0 0"/><limit lower="-1" upper="1.5"/><mimic joint="j1" multiplier="0.7" offset="0.1"/></joint>
 <joint name="j3" type="prismatic"><parent link="b"/><child link="c"/><origin xyz="0 0.01 0.04" rpy="0 1 0"/><axis xyz="0 0 1"/><limit lower="0" upper="0.02"/></joint>
</robot>
