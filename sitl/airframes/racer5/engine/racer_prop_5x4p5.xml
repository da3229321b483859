<?xml version="1.0"?>
<!-- 5.1 x 4.5 inch two-blade racing propeller. Coefficients are a smooth fit to typical
     static-test figures for this size: CT0 = 0.118, CP0 = 0.054, zero thrust near J = 0.95. -->
<propeller name="racer prop 5x4.5" version="1.1">
  <ixx unit="KG*M2"> 7.0e-06 </ixx>
  <diameter unit="IN"> 5.1 </diameter>
  <numblades> 2 </numblades>
  <constspeed> 0 </constspeed>
  <table name="C_THRUST" type="internal">
    <tableData>
      0.000  0.1180
      0.040  0.1170
      0.080  0.1151
      0.120  0.1127
      0.160  0.1098
      0.200  0.1066
      0.240  0.1030
      0.280  0.0991
      0.320  0.0949
      0.360  0.0905
      0.400  0.0858
      0.440  0.0808
      0.480  0.0756
      0.520  0.0702
      0.560  0.0646
      0.600  0.0588
      0.640  0.0528
      0.680  0.0465
      0.720  0.0401
      0.760  0.0336
      0.800  0.0268
      0.840  0.0199
      0.880  0.0128
      0.920  0.0055
      0.960  -0.0010
      1.000  -0.0050
    </tableData>
  </table>
  <table name="C_POWER" type="internal">
    <tableData>
      0.000  0.0540
      0.040  0.0540
      0.080  0.0538
      0.120  0.0536
      0.160  0.0532
      0.200  0.0528
      0.240  0.0523
      0.280  0.0517
      0.320  0.0510
      0.360  0.0502
      0.400  0.0492
      0.440  0.0483
      0.480  0.0472
      0.520  0.0460
      0.560  0.0447
      0.600  0.0433
      0.640  0.0418
      0.680  0.0403
      0.720  0.0386
      0.760  0.0368
      0.800  0.0350
      0.840  0.0330
      0.880  0.0310
      0.920  0.0289
      0.960  0.0266
      1.000  0.0243
    </tableData>
  </table>
</propeller>
