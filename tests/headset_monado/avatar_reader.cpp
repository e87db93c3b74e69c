// What a lab's module reads of gazexr's avatar (DESIGN §10), through
// YARP's own clients, for tests/headset_monado/avatar_yarp.rs.
//
// Usage: avatar_reader LOCAL JOYPAD SECONDS
// The transforms come through frameTransformGet_nwc_yarp, the client
// device frameTransformClient builds on: 3.5.0's frameTransformClient
// needs an XML file its pip build does not install, so its Get side is
// opened alone; it reads the server back through the server's own Get
// RPC. The joypad comes through JoypadControlClient, opened (tried again
// every 0.5 s) once JOYPAD's ports exist. Every 50 ms it prints one `tf PARENT CHILD STAMP TX TY TZ
// QW QX QY QZ` line per transform and, once the joypad is open, one
// `joy B... | A... | S...` line, until SECONDS have passed.

#include <yarp/dev/IFrameTransformStorage.h>
#include <yarp/dev/IJoypadController.h>
#include <yarp/dev/PolyDriver.h>
#include <yarp/math/FrameTransform.h>
#include <yarp/os/Network.h>
#include <yarp/os/Property.h>
#include <yarp/os/Time.h>
#include <yarp/sig/Vector.h>

#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

static void print_joypad(yarp::dev::IJoypadController* joypad)
{
    unsigned int buttons = 0, axes = 0, sticks = 0;
    if (!joypad->getButtonCount(buttons) || !joypad->getAxisCount(axes) || !joypad->getStickCount(sticks)) {
        std::printf("joy counts-failed\n");
        return;
    }
    std::printf("joy");
    for (unsigned int i = 0; i < buttons; ++i) {
        float v = 0;
        std::printf(" %g", joypad->getButton(i, v) ? v : -1.0f);
    }
    std::printf(" |");
    for (unsigned int i = 0; i < axes; ++i) {
        double v = 0;
        std::printf(" %g", joypad->getAxis(i, v) ? v : -1.0);
    }
    std::printf(" |");
    for (unsigned int i = 0; i < sticks; ++i) {
        yarp::sig::Vector v;
        if (joypad->getStick(i, v, yarp::dev::IJoypadController::JypCtrlcoord_CARTESIAN) && v.size() == 2) {
            std::printf(" %g %g", v[0], v[1]);
        }
    }
    std::printf("\n");
}

int main(int argc, char** argv)
{
    if (argc != 4) {
        std::fprintf(stderr, "usage: %s LOCAL JOYPAD SECONDS\n", argv[0]);
        return 2;
    }
    const std::string local = argv[1];
    const std::string joypad_remote = argv[2];
    const double seconds = std::atof(argv[3]);
    yarp::os::Network network;
    yarp::os::Property tf_options;
    tf_options.put("device", "frameTransformGet_nwc_yarp");
    tf_options.put("rpc_port_client", local + "/tf/rpc");
    tf_options.put("input_streaming_port", local + "/tf/stream:i");
    yarp::dev::PolyDriver tf_driver;
    if (!tf_driver.open(tf_options)) {
        std::printf("tf-open-failed\n");
        std::fflush(stdout);
        return 1;
    }
    yarp::dev::IFrameTransformStorageGet* tf = nullptr;
    if (!tf_driver.view(tf) || tf == nullptr) {
        std::printf("tf-no-interface\n");
        std::fflush(stdout);
        return 1;
    }
    yarp::dev::PolyDriver joypad_driver;
    yarp::dev::IJoypadController* joypad = nullptr;
    const double start = yarp::os::Time::now();
    double last_try = -1.0;
    while (yarp::os::Time::now() - start < seconds) {
        std::vector<yarp::math::FrameTransform> transforms;
        if (tf->getTransforms(transforms)) {
            for (const auto& t : transforms) {
                std::printf("tf %s %s %.9f %.17g %.17g %.17g %.17g %.17g %.17g %.17g\n",
                            t.src_frame_id.c_str(), t.dst_frame_id.c_str(), t.timestamp,
                            t.translation.tX, t.translation.tY, t.translation.tZ,
                            t.rotation.w(), t.rotation.x(), t.rotation.y(), t.rotation.z());
            }
        }
        const double now = yarp::os::Time::now();
        // The stock client's open fails while the server's ports are not
        // there yet: tried again every 0.5 s.
        if (joypad == nullptr && now - last_try > 0.5) {
            last_try = now;
            yarp::os::Property options;
            options.put("device", "JoypadControlClient");
            options.put("local", local + "/joypad");
            options.put("remote", joypad_remote);
            if (joypad_driver.open(options) && joypad_driver.view(joypad) && joypad != nullptr) {
                // The stock client reads its stick buffer unchecked before
                // the first stick message: give the streams a moment.
                yarp::os::Time::delay(0.2);
            } else {
                std::printf("joy-open-failed\n");
                joypad_driver.close();
                joypad = nullptr;
            }
        }
        if (joypad != nullptr) {
            print_joypad(joypad);
        }
        std::fflush(stdout);
        yarp::os::Time::delay(0.05);
    }
    return 0;
}
