# Held-out lap, 1.40 km, for right-hand curves: the training lap (highway) turns mostly
# left. A clockwise loop (the arcs sum to -360 degrees): right curves of 60, 80, 120 and
# 200 m and one 100 m left kink into an S-bend. Format: docs/tracks.md.
name: righty
pieces:
  - straight: 0                       # 0: free, solved so the loop closes (33.9 m)
  - arc: {radius: 120, angle: -60}    # 1: fast right
  - straight: 200                     # 2
  - arc: {radius: 60, angle: -120}    # 3: tight right
  - straight: 150                     # 4
  - arc: {radius: 100, angle: 60}     # 5: left kink ...
  - arc: {radius: 80, angle: -150}    # 6: ... into a long right
  - straight: 0                       # 7: free (133.2 m)
  - arc: {radius: 200, angle: -90}    # 8: sweeping right back to the start
free: [0, 7]
