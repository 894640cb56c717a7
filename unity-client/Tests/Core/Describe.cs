// A decoded message as the JSON tree the fixtures hold (the Rust types' serde form), so a
// fixture's .json can be compared with what the C# codec decoded.
using System;
using System.Collections.Generic;
using Vrgps.Core;

namespace Vrgps.Tests
{
    public static class Describe
    {
        static SortedDictionary<string, object> Obj() { return new SortedDictionary<string, object>(StringComparer.Ordinal); }

        static List<object> V3(Vec3 v) { return new List<object> { (double)v.X, (double)v.Y, (double)v.Z }; }

        static List<object> Q(Quat q) { return new List<object> { (double)q.X, (double)q.Y, (double)q.Z, (double)q.W }; }

        static List<object> Floats(float[] f)
        {
            var l = new List<object>();
            foreach (var v in f) l.Add((double)v);
            return l;
        }

        /// <summary>CamelCase enum name to snake_case.</summary>
        public static string Snake(string name)
        {
            var b = new System.Text.StringBuilder();
            for (int i = 0; i < name.Length; i++)
            {
                if (char.IsUpper(name[i]) && i > 0) b.Append('_');
                b.Append(char.ToLowerInvariant(name[i]));
            }
            return b.ToString();
        }

        static string TimeSourceName(TimeSource t)
        {
            switch (t)
            {
                case TimeSource.SensorMidExposure: return "sensor_mid_exposure";
                case TimeSource.GlobalTime: return "global_timestamp";
                default: return "arrival";
            }
        }

        static object Hand(Hand h)
        {
            var o = Obj();
            o["tracked"] = h.Tracked;
            o["confidence"] = (double)h.Confidence;
            o["pinch_strength"] = (double)h.PinchStrength;
            var joints = new List<object>();
            foreach (var j in h.Joints)
            {
                var jo = Obj();
                jo["position"] = V3(j.Position);
                jo["rotation"] = Q(j.Rotation);
                jo["radius_m"] = (double)j.RadiusM;
                jo["flags"] = (long)j.Flags;
                joints.Add(jo);
            }
            o["joints"] = joints;
            return o;
        }

        static object Intrinsics(Intrinsics i)
        {
            var o = Obj();
            o["width"] = (long)i.Width;
            o["height"] = (long)i.Height;
            o["fx"] = (double)i.Fx;
            o["fy"] = (double)i.Fy;
            o["cx"] = (double)i.Cx;
            o["cy"] = (double)i.Cy;
            o["model"] = Snake(i.Model.ToString());
            o["coeffs"] = Floats(i.Coeffs);
            return o;
        }

        /// <summary>The message's tree: {"type": ..., "body": {...}}.</summary>
        public static object Of(Message m)
        {
            var b = Obj();
            switch (m.Type)
            {
                case MessageType.Hello:
                {
                    var h = (Hello)m;
                    b["protocol_version"] = (long)h.ProtocolVersion;
                    b["device_id"] = h.DeviceId;
                    b["app_version"] = h.AppVersion;
                    b["tracking_origin"] = Snake(h.TrackingOrigin.ToString());
                    b["interacting_hand"] = Snake(h.InteractingHand.ToString());
                    break;
                }
                case MessageType.HeadsetPose:
                {
                    var p = (HeadsetPose)m;
                    b["headset_ns"] = p.HeadsetNs;
                    b["seq"] = (long)p.Seq;
                    b["position"] = V3(p.Position);
                    b["rotation"] = Q(p.Rotation);
                    b["tracking"] = Snake(p.Tracking.ToString());
                    b["recording"] = p.Recording;
                    break;
                }
                case MessageType.Hands:
                {
                    var h = (Hands)m;
                    b["headset_ns"] = h.HeadsetNs;
                    b["seq"] = (long)h.Seq;
                    b["left"] = Hand(h.Left);
                    b["right"] = Hand(h.Right);
                    break;
                }
                case MessageType.VirtualPoint:
                {
                    var v = (VirtualPoint)m;
                    b["headset_ns"] = v.HeadsetNs;
                    b["point"] = Snake(v.Point.ToString());
                    b["action"] = Snake(v.Action.ToString());
                    b["position"] = V3(v.Position);
                    break;
                }
                case MessageType.SessionControl:
                {
                    var c = (SessionControl)m;
                    b["headset_ns"] = c.HeadsetNs;
                    b["request_id"] = (long)c.RequestId;
                    var cmd = Obj();
                    cmd["command"] = Snake(c.Command.ToString());
                    if (c.Command == Command.SelectObject)
                    {
                        cmd["object_id"] = c.ObjectId;
                        cmd["part_class"] = Snake(c.PartClass.ToString());
                    }
                    if (c.Command == Command.SetView) cmd["view_index"] = (long)c.ViewIndex;
                    b["command"] = cmd;
                    break;
                }
                case MessageType.ClockPing:
                {
                    var p = (ClockPing)m;
                    b["seq"] = (long)p.Seq;
                    b["t1_headset_ns"] = p.T1HeadsetNs;
                    break;
                }
                case MessageType.ClockPong:
                {
                    var p = (ClockPong)m;
                    b["seq"] = (long)p.Seq;
                    b["t1_headset_ns"] = p.T1HeadsetNs;
                    b["t2_host_ns"] = p.T2HostNs;
                    b["t3_host_ns"] = p.T3HostNs;
                    b["t4_headset_ns"] = p.T4HeadsetNs;
                    break;
                }
                case MessageType.Status:
                {
                    var s = (Status)m;
                    b["headset_ns"] = s.HeadsetNs;
                    b["battery_level"] = (double)s.BatteryLevel;
                    b["charging"] = s.Charging;
                    b["tracking_lost"] = s.TrackingLost;
                    b["recentre_count"] = (long)s.RecentreCount;
                    break;
                }
                case MessageType.CameraInfo:
                {
                    var c = (CameraInfo)m;
                    b["host_ns"] = c.HostNs;
                    b["serial"] = c.Serial;
                    b["model"] = c.Model;
                    b["firmware"] = c.Firmware;
                    b["fps"] = (long)c.Fps;
                    b["colour"] = Intrinsics(c.Colour);
                    b["depth"] = Intrinsics(c.Depth);
                    b["depth_scale_m"] = (double)c.DepthScaleM;
                    var e = Obj();
                    e["rotation"] = Floats(c.Rotation);
                    e["translation_m"] = V3(c.TranslationM);
                    b["colour_from_depth"] = e;
                    b["time_source"] = TimeSourceName(c.TimeSource);
                    break;
                }
                case MessageType.RgbdFrame:
                {
                    var f = (RgbdFrame)m;
                    b["host_ns"] = f.HostNs;
                    b["sensor_timestamp_us"] = f.SensorTimestampUs;
                    b["colour_frame_number"] = (long)f.ColourFrameNumber;
                    b["depth_frame_number"] = (long)f.DepthFrameNumber;
                    var c = Obj();
                    c["encoding"] = f.ColourEncoding == ColourEncoding.Jpeg ? "jpeg" : "rgb8";
                    c["width"] = (long)f.ColourWidth;
                    c["height"] = (long)f.ColourHeight;
                    c["data"] = Convert.ToBase64String(f.ColourData);
                    b["colour"] = c;
                    var d = Obj();
                    d["encoding"] = "z16";
                    d["width"] = (long)f.DepthWidth;
                    d["height"] = (long)f.DepthHeight;
                    d["aligned_to_colour"] = f.AlignedToColour;
                    d["data"] = Convert.ToBase64String(f.DepthData);
                    b["depth"] = d;
                    break;
                }
                case MessageType.Ack:
                    b["request_id"] = (long)((Ack)m).RequestId;
                    break;
                case MessageType.RecordingState:
                {
                    var s = (RecordingState)m;
                    b["host_ns"] = s.HostNs;
                    b["state"] = Snake(s.State.ToString());
                    b["take_count"] = (long)s.TakeCount;
                    b["episode_id"] = s.EpisodeId;
                    break;
                }
                case MessageType.Reject:
                {
                    var r = (Reject)m;
                    b["request_id"] = (long)r.RequestId;
                    b["rejected_type"] = (long)r.RejectedType;
                    b["code"] = Snake(r.Code.ToString());
                    b["reason"] = r.Reason;
                    break;
                }
            }
            var o = Obj();
            o["type"] = Snake(m.Type.ToString());
            o["body"] = b;
            return o;
        }
    }
}
