<?xml version="1.0" encoding="UTF-8"?>
<!-- digsight sample: a trench around the prototype excavator (cab at (0, 0, 2.5) m in the
     project frame, digging north). Line 7 m north, a clockwise (right-turning) arc of radius
     60 m and length 6 m, then a line of 5 m: 18 m, stations 0 to 18. Bottom profile: -1 %
     then -2 % with a 10 m parabolic curve at the PVI at station 9. Cross-sections: bottom
     0.8 m, left side 0.5 run per rise, right side 1.0, 1.5 m deep. LandXML offsets negative
     to the left. Coordinates are "northing easting". -->
<LandXML xmlns="http://www.landxml.org/schema/LandXML-1.2" version="1.2" date="2026-12-13" time="15:00:00">
  <Units>
    <Metric linearUnit="meter" areaUnit="squareMeter" volumeUnit="cubicMeter" angularUnit="radians" directionUnit="radians"/>
  </Units>
  <Project name="digsight prototype"/>
  <Application name="digsight" version="0.1.0" manufacturer="digsight"/>
  <Alignments name="samples">
    <Alignment name="Curved trench" length="18.000000" staStart="0.000000">
      <CoordGeom>
        <Line staStart="0.000000" length="7.000000">
          <Start>3.000000000 0.500000000</Start>
          <End>10.000000000 0.500000000</End>
        </Line>
        <Curve rot="cw" crvType="arc" radius="60.000000" staStart="7.000000" length="6.000000">
          <Start>10.000000000 0.500000000</Start>
          <Center>10.000000000 60.500000000</Center>
          <End>15.990004998810 0.799750083318</End>
        </Curve>
        <Line staStart="13.000000" length="5.000000">
          <Start>15.990004998810 0.799750083318</Start>
          <End>20.965025825200 1.298917166553</End>
        </Line>
      </CoordGeom>
      <Profile name="Curved trench">
        <ProfAlign name="Trench bottom">
          <PVI>0.000 -1.000</PVI>
          <ParaCurve length="10.000">9.000 -1.090</ParaCurve>
          <PVI>18.000 -1.270</PVI>
        </ProfAlign>
      </Profile>
      <CrossSects>
        <CrossSect name="0" sta="0.000">
          <DesignCrossSectSurf name="trench">
            <PntList2D>-1.150 0.5000 -0.400 -1.0000 0.400 -1.0000 1.900 0.5000</PntList2D>
          </DesignCrossSectSurf>
        </CrossSect>
        <CrossSect name="6" sta="6.000">
          <DesignCrossSectSurf name="trench">
            <PntList2D>-1.150 0.4380 -0.400 -1.0620 0.400 -1.0620 1.900 0.4380</PntList2D>
          </DesignCrossSectSurf>
        </CrossSect>
        <CrossSect name="12" sta="12.000">
          <DesignCrossSectSurf name="trench">
            <PntList2D>-1.150 0.3480 -0.400 -1.1520 0.400 -1.1520 1.900 0.3480</PntList2D>
          </DesignCrossSectSurf>
        </CrossSect>
        <CrossSect name="18" sta="18.000">
          <DesignCrossSectSurf name="trench">
            <PntList2D>-1.150 0.2300 -0.400 -1.2700 0.400 -1.2700 1.900 0.2300</PntList2D>
          </DesignCrossSectSurf>
        </CrossSect>
      </CrossSects>
    </Alignment>
  </Alignments>
</LandXML>
