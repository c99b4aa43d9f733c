"""The camera service (role "camera"): RealSense, OpenCV or folder frames onto camera/rgb, camera/depth,
camera/info and camera/rgb_jpeg, exactly as the simulator publishes them (docs/camera.md)."""
