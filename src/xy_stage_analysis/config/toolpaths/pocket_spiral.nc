%
(pocket spiral: half circles of growing radius, then a finishing circle)
G17 G21 G90 G91.1
G0 X0 Y0
F1200
G3 X4 Y0 I2 J0
G3 X-4 Y0 R4
G3 X8 Y0 I6 J0
G3 X-8 Y0 R8
G3 X12 Y0 I10 J0
G3 I-10 J0 (finishing circle: no X Y, a full turn)
G1 X8 (step in)
G2 X2 Y6 R-6 (270 deg)
M30
%
