<?xml version="1.0" encoding="UTF-8"?>
<!-- digsight sample: a finished surface ahead of the prototype excavator, x -1.5..2.5 m,
     y 2..18 m on a 1 m x 4 m grid (25 points, ids from 101, 32 faces). The plane
     z = 0.5 + 0.02 x - 0.01 y, with the point at (0.5, 10) raised 0.1 m (a mound, to test
     the interpolation). Points are "northing easting elevation". -->
<LandXML xmlns="http://www.landxml.org/schema/LandXML-1.2" version="1.2" date="2026-12-13" time="15:00:00">
  <Units>
    <Metric linearUnit="meter" areaUnit="squareMeter" volumeUnit="cubicMeter" angularUnit="radians" directionUnit="radians"/>
  </Units>
  <Application name="digsight" version="0.1.0" manufacturer="digsight"/>
  <Surfaces>
    <Surface name="Finished surface">
      <Definition surfType="TIN">
        <Pnts>
        <P id="101">2.000 -1.500 0.4500</P>
        <P id="102">2.000 -0.500 0.4700</P>
        <P id="103">2.000 0.500 0.4900</P>
        <P id="104">2.000 1.500 0.5100</P>
        <P id="105">2.000 2.500 0.5300</P>
        <P id="106">6.000 -1.500 0.4100</P>
        <P id="107">6.000 -0.500 0.4300</P>
        <P id="108">6.000 0.500 0.4500</P>
        <P id="109">6.000 1.500 0.4700</P>
        <P id="110">6.000 2.500 0.4900</P>
        <P id="111">10.000 -1.500 0.3700</P>
        <P id="112">10.000 -0.500 0.3900</P>
        <P id="113">10.000 0.500 0.5100</P>
        <P id="114">10.000 1.500 0.4300</P>
        <P id="115">10.000 2.500 0.4500</P>
        <P id="116">14.000 -1.500 0.3300</P>
        <P id="117">14.000 -0.500 0.3500</P>
        <P id="118">14.000 0.500 0.3700</P>
        <P id="119">14.000 1.500 0.3900</P>
        <P id="120">14.000 2.500 0.4100</P>
        <P id="121">18.000 -1.500 0.2900</P>
        <P id="122">18.000 -0.500 0.3100</P>
        <P id="123">18.000 0.500 0.3300</P>
        <P id="124">18.000 1.500 0.3500</P>
        <P id="125">18.000 2.500 0.3700</P>
        </Pnts>
        <Faces>
        <F>101 102 107</F>
        <F>101 107 106</F>
        <F>102 103 108</F>
        <F>102 108 107</F>
        <F>103 104 109</F>
        <F>103 109 108</F>
        <F>104 105 110</F>
        <F>104 110 109</F>
        <F>106 107 112</F>
        <F>106 112 111</F>
        <F>107 108 113</F>
        <F>107 113 112</F>
        <F>108 109 114</F>
        <F>108 114 113</F>
        <F>109 110 115</F>
        <F>109 115 114</F>
        <F>111 112 117</F>
        <F>111 117 116</F>
        <F>112 113 118</F>
        <F>112 118 117</F>
        <F>113 114 119</F>
        <F>113 119 118</F>
        <F>114 115 120</F>
        <F>114 120 119</F>
        <F>116 117 122</F>
        <F>116 122 121</F>
        <F>117 118 123</F>
        <F>117 123 122</F>
        <F>118 119 124</F>
        <F>118 124 123</F>
        <F>119 120 125</F>
        <F>119 125 124</F>
        </Faces>
      </Definition>
    </Surface>
  </Surfaces>
</LandXML>
