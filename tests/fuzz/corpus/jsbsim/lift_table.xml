<?xml version="1.0"?>
<fdm_config name="fuzz seed">
<metrics><wingarea unit="FT2">10</wingarea><wingspan unit="FT">5</wingspan><chord unit="FT">2</chord></metrics>
<aerodynamics>
<axis name="LIFT">
<function name="aero/coefficient/CLalpha">
<product>
<property>aero/qbar-area</property>
<table>
<independentVar lookup="row">aero/alpha-rad</independentVar>
<independentVar lookup="column">aero/beta-rad</independentVar>
<tableData>
      -0.1  0.1
0.0   0.0   0.1
0.2   1.0   1.2
</tableData>
</table>
</product>
</function>
</axis>
<axis name="DRAG">
<function name="aero/coefficient/CD0">
<product><property>aero/qbar-area</property><value>0.03</value></product>
</function>
</axis>
<axis name="PITCH">
<function name="aero/coefficient/Cmq">
<product><property>aero/qbar-area</property><property>metrics/cbarw-ft</property>
<property>velocities/q-aero-rad_sec</property><property>aero/ci2vel</property><value>-12</value></product>
</function>
</axis>
</aerodynamics>
</fdm_config>
