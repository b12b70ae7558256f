<?xml version='1.0' encoding='UTF-8'?>
<!-- ehb_hil: a HIL run as the paper's Fig. 15-17 (docs/viewing.md). Open the bag's MCAP file with
     "Use the timestamp in the message (if present)": the header stamp, the sample time t_k; every curve is a Lua series
     (customMathEquations) over the rig topics, in SI units: rad, rad/s, N·m. -->
<root>
 <tabbed_widget name="Main Window" parent="main_window">
  <Tab tab_name="HIL run: tracking, error, torque" containers="1">
   <Container>
     <DockSplitter orientation="-" count="3" sizes="0.333333;0.333333;0.333333">
      <DockArea name="(a) driven-gear angle x1, expected x_d, ideal r [rad] against sample time t [s]">
        <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
         <range left="0.000000" right="10.000000" top="1.000000" bottom="-1.000000"/>
         <limitY/>
         <curve name="x_d expected [rad]" color="#000000"/>
         <curve name="r ideal profile [rad]" color="#7f7f7f"/>
         <curve name="x1 driven gear [rad]" color="#d62728"/>
        </plot>
      </DockArea>
      <DockArea name="(b) tracking error [rad] against sample time t [s]">
        <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
         <range left="0.000000" right="10.000000" top="1.000000" bottom="-1.000000"/>
         <limitY/>
         <curve name="x1 − r (true) [rad]" color="#9467bd"/>
         <curve name="x1 − x_d (true) [rad]" color="#d62728"/>
         <curve name="z1 controller (measured) [rad]" color="#1f77b4"/>
        </plot>
      </DockArea>
      <DockArea name="(c) control torque u [N·m] against sample time t [s]">
        <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
         <range left="0.000000" right="10.000000" top="1.000000" bottom="-1.000000"/>
         <limitY/>
         <curve name="u command [N·m]" color="#1f77b4"/>
         <curve name="u applied [N·m]" color="#ff7f0e"/>
        </plot>
      </DockArea>
     </DockSplitter>
   </Container>
  </Tab>
  <Tab tab_name="Observer: estimates against truth" containers="1">
   <Container>
     <DockSplitter orientation="-" count="2" sizes="0.500000;0.500000">
      <DockSplitter orientation="|" count="2" sizes="0.500000;0.500000">
        <DockArea name="(d) x1 driven-gear angle: estimate and truth [rad] against sample time t [s]">
          <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
           <range left="0.000000" right="10.000000" top="1.000000" bottom="-1.000000"/>
           <limitY/>
           <curve name="x1 driven gear [rad]" color="#d62728"/>
           <curve name="x1_hat estimate [rad]" color="#1f77b4"/>
          </plot>
        </DockArea>
        <DockArea name="(d) x2 driven-gear rate: estimate and truth [rad·s⁻¹] against sample time t [s]">
          <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
           <range left="0.000000" right="10.000000" top="1.000000" bottom="-1.000000"/>
           <limitY/>
           <curve name="x2 driven-gear rate [rad·s⁻¹]" color="#d62728"/>
           <curve name="x2_hat estimate [rad·s⁻¹]" color="#1f77b4"/>
          </plot>
        </DockArea>
      </DockSplitter>
      <DockSplitter orientation="|" count="2" sizes="0.500000;0.500000">
        <DockArea name="(d) x3 motor angle: estimate and truth [rad] against sample time t [s]">
          <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
           <range left="0.000000" right="10.000000" top="1.000000" bottom="-1.000000"/>
           <limitY/>
           <curve name="x3 motor angle [rad]" color="#d62728"/>
           <curve name="x3_hat estimate [rad]" color="#1f77b4"/>
          </plot>
        </DockArea>
        <DockArea name="(d) x4 motor rate: estimate and truth [rad·s⁻¹] against sample time t [s]">
          <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
           <range left="0.000000" right="10.000000" top="1.000000" bottom="-1.000000"/>
           <limitY/>
           <curve name="x4 motor rate [rad·s⁻¹]" color="#d62728"/>
           <curve name="x4_hat estimate [rad·s⁻¹]" color="#1f77b4"/>
          </plot>
        </DockArea>
      </DockSplitter>
     </DockSplitter>
   </Container>
  </Tab>
  <currentTabIndex index="0"/>
 </tabbed_widget>
 <use_relative_time_offset enabled="0"/>
 <customMathEquations>
  <snippet name="x1 driven gear [rad]" language="lua">
   <global></global>
   <function>-- PlotJuggler places a message stamped 0 (the sample t = 0) at its receive time, which would
-- stretch the time axis to the wall clock: that one sample is left out.
if v1 == 0 and v2 == 0 then return {} end
return value</function>
   <linked_source>/ehb/truth/driven_gear/position</linked_source>
   <additional_sources>
    <v1>/ehb/truth/header/stamp/sec</v1>
    <v2>/ehb/truth/header/stamp/nanosec</v2>
   </additional_sources>
  </snippet>
  <snippet name="x_d expected [rad]" language="lua">
   <global></global>
   <function>-- PlotJuggler places a message stamped 0 (the sample t = 0) at its receive time, which would
-- stretch the time axis to the wall clock: that one sample is left out.
if v1 == 0 and v2 == 0 then return {} end
return value</function>
   <linked_source>/ehb/reference/points[0]/positions[0]</linked_source>
   <additional_sources>
    <v1>/ehb/reference/header/stamp/sec</v1>
    <v2>/ehb/reference/header/stamp/nanosec</v2>
   </additional_sources>
  </snippet>
  <snippet name="r ideal profile [rad]" language="lua">
   <global></global>
   <function>-- PlotJuggler places a message stamped 0 (the sample t = 0) at its receive time, which would
-- stretch the time axis to the wall clock: that one sample is left out.
if v1 == 0 and v2 == 0 then return {} end
return value</function>
   <linked_source>/ehb/reference/points[0]/effort[2]</linked_source>
   <additional_sources>
    <v1>/ehb/reference/header/stamp/sec</v1>
    <v2>/ehb/reference/header/stamp/nanosec</v2>
   </additional_sources>
  </snippet>
  <snippet name="x1 − r (true) [rad]" language="lua">
   <global></global>
   <function>-- e = x1 - r, the error against the ideal profile; v1 = r of the same sample (same stamp)
-- PlotJuggler places a message stamped 0 (the sample t = 0) at its receive time, which would
-- stretch the time axis to the wall clock: that one sample is left out.
if v2 == 0 and v3 == 0 then return {} end
return value - v1</function>
   <linked_source>/ehb/truth/driven_gear/position</linked_source>
   <additional_sources>
    <v1>/ehb/reference/points[0]/effort[2]</v1>
    <v2>/ehb/truth/header/stamp/sec</v2>
    <v3>/ehb/truth/header/stamp/nanosec</v3>
   </additional_sources>
  </snippet>
  <snippet name="x1 − x_d (true) [rad]" language="lua">
   <global></global>
   <function>-- x1 - x_d; v1 = x_d of the same sample (same stamp)
-- PlotJuggler places a message stamped 0 (the sample t = 0) at its receive time, which would
-- stretch the time axis to the wall clock: that one sample is left out.
if v2 == 0 and v3 == 0 then return {} end
return value - v1</function>
   <linked_source>/ehb/truth/driven_gear/position</linked_source>
   <additional_sources>
    <v1>/ehb/reference/points[0]/positions[0]</v1>
    <v2>/ehb/truth/header/stamp/sec</v2>
    <v3>/ehb/truth/header/stamp/nanosec</v3>
   </additional_sources>
  </snippet>
  <snippet name="z1 controller (measured) [rad]" language="lua">
   <global></global>
   <function>-- PlotJuggler places a message stamped 0 (the sample t = 0) at its receive time, which would
-- stretch the time axis to the wall clock: that one sample is left out.
if v1 == 0 and v2 == 0 then return {} end
return value</function>
   <linked_source>/ehb/controller/state/z1/position</linked_source>
   <additional_sources>
    <v1>/ehb/controller/state/header/stamp/sec</v1>
    <v2>/ehb/controller/state/header/stamp/nanosec</v2>
   </additional_sources>
  </snippet>
  <snippet name="u command [N·m]" language="lua">
   <global></global>
   <function>-- PlotJuggler places a message stamped 0 (the sample t = 0) at its receive time, which would
-- stretch the time axis to the wall clock: that one sample is left out.
if v1 == 0 and v2 == 0 then return {} end
return value</function>
   <linked_source>/ehb/command/motor/effort</linked_source>
   <additional_sources>
    <v1>/ehb/command/header/stamp/sec</v1>
    <v2>/ehb/command/header/stamp/nanosec</v2>
   </additional_sources>
  </snippet>
  <snippet name="u applied [N·m]" language="lua">
   <global></global>
   <function>-- PlotJuggler places a message stamped 0 (the sample t = 0) at its receive time, which would
-- stretch the time axis to the wall clock: that one sample is left out.
if v1 == 0 and v2 == 0 then return {} end
return value</function>
   <linked_source>/ehb/truth/drive_gear/effort</linked_source>
   <additional_sources>
    <v1>/ehb/truth/header/stamp/sec</v1>
    <v2>/ehb/truth/header/stamp/nanosec</v2>
   </additional_sources>
  </snippet>
  <snippet name="x2 driven-gear rate [rad·s⁻¹]" language="lua">
   <global></global>
   <function>-- PlotJuggler places a message stamped 0 (the sample t = 0) at its receive time, which would
-- stretch the time axis to the wall clock: that one sample is left out.
if v1 == 0 and v2 == 0 then return {} end
return value</function>
   <linked_source>/ehb/truth/driven_gear/velocity</linked_source>
   <additional_sources>
    <v1>/ehb/truth/header/stamp/sec</v1>
    <v2>/ehb/truth/header/stamp/nanosec</v2>
   </additional_sources>
  </snippet>
  <snippet name="x3 motor angle [rad]" language="lua">
   <global></global>
   <function>-- PlotJuggler places a message stamped 0 (the sample t = 0) at its receive time, which would
-- stretch the time axis to the wall clock: that one sample is left out.
if v1 == 0 and v2 == 0 then return {} end
return value</function>
   <linked_source>/ehb/truth/drive_gear/position</linked_source>
   <additional_sources>
    <v1>/ehb/truth/header/stamp/sec</v1>
    <v2>/ehb/truth/header/stamp/nanosec</v2>
   </additional_sources>
  </snippet>
  <snippet name="x4 motor rate [rad·s⁻¹]" language="lua">
   <global></global>
   <function>-- PlotJuggler places a message stamped 0 (the sample t = 0) at its receive time, which would
-- stretch the time axis to the wall clock: that one sample is left out.
if v1 == 0 and v2 == 0 then return {} end
return value</function>
   <linked_source>/ehb/truth/drive_gear/velocity</linked_source>
   <additional_sources>
    <v1>/ehb/truth/header/stamp/sec</v1>
    <v2>/ehb/truth/header/stamp/nanosec</v2>
   </additional_sources>
  </snippet>
  <snippet name="x1_hat estimate [rad]" language="lua">
   <global></global>
   <function>-- PlotJuggler places a message stamped 0 (the sample t = 0) at its receive time, which would
-- stretch the time axis to the wall clock: that one sample is left out.
if v1 == 0 and v2 == 0 then return {} end
return value</function>
   <linked_source>/ehb/controller/state/x1_hat/position</linked_source>
   <additional_sources>
    <v1>/ehb/controller/state/header/stamp/sec</v1>
    <v2>/ehb/controller/state/header/stamp/nanosec</v2>
   </additional_sources>
  </snippet>
  <snippet name="x2_hat estimate [rad·s⁻¹]" language="lua">
   <global></global>
   <function>-- PlotJuggler places a message stamped 0 (the sample t = 0) at its receive time, which would
-- stretch the time axis to the wall clock: that one sample is left out.
if v1 == 0 and v2 == 0 then return {} end
return value</function>
   <linked_source>/ehb/controller/state/x2_hat/position</linked_source>
   <additional_sources>
    <v1>/ehb/controller/state/header/stamp/sec</v1>
    <v2>/ehb/controller/state/header/stamp/nanosec</v2>
   </additional_sources>
  </snippet>
  <snippet name="x3_hat estimate [rad]" language="lua">
   <global></global>
   <function>-- PlotJuggler places a message stamped 0 (the sample t = 0) at its receive time, which would
-- stretch the time axis to the wall clock: that one sample is left out.
if v1 == 0 and v2 == 0 then return {} end
return value</function>
   <linked_source>/ehb/controller/state/x3_hat/position</linked_source>
   <additional_sources>
    <v1>/ehb/controller/state/header/stamp/sec</v1>
    <v2>/ehb/controller/state/header/stamp/nanosec</v2>
   </additional_sources>
  </snippet>
  <snippet name="x4_hat estimate [rad·s⁻¹]" language="lua">
   <global></global>
   <function>-- PlotJuggler places a message stamped 0 (the sample t = 0) at its receive time, which would
-- stretch the time axis to the wall clock: that one sample is left out.
if v1 == 0 and v2 == 0 then return {} end
return value</function>
   <linked_source>/ehb/controller/state/x4_hat/position</linked_source>
   <additional_sources>
    <v1>/ehb/controller/state/header/stamp/sec</v1>
    <v2>/ehb/controller/state/header/stamp/nanosec</v2>
   </additional_sources>
  </snippet>
 </customMathEquations>
</root>
