<?xml version="1.0"?>
<!-- 2306-class racing motor, 2300 KV, on a 4S pack (16.8 V full). -->
<brushless_dc_motor name="racer 2306 2300KV">
  <velocityconstant> 2300 </velocityconstant>
  <coilresistance> 0.075 </coilresistance>
  <noloadcurrent> 1.2 </noloadcurrent>
  <maxvolts> 16.8 </maxvolts>
</brushless_dc_motor>
