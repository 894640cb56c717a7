// Frames: header (magic, version, type, length, CRC) then the payload (docs/protocol.md).
using System;

namespace Vrgps.Core
{
    /// <summary>Encodes messages to frames and decodes frames, checking everything the
    /// protocol says a receiver checks, in its order.</summary>
    public static class Codec
    {
        static readonly byte[] Magic = { (byte)'V', (byte)'R', (byte)'G', (byte)'P' };

        /// <summary>The frame of a message.</summary>
        public static byte[] Encode(Message m)
        {
            var w = new WireWriter();
            EncodePayload(m, w);
            var payload = w.ToArray();
            var frame = new byte[Wire.HeaderLength + payload.Length];
            Array.Copy(Magic, frame, 4);
            Put16(frame, 4, Wire.Version);
            Put16(frame, 6, (ushort)m.Type);
            Put32(frame, 8, (uint)payload.Length);
            Array.Copy(payload, 0, frame, Wire.HeaderLength, payload.Length);
            uint crc = Crc32.Update(0xFFFFFFFFu, frame, 4, 8);
            crc = Crc32.Update(crc, frame, Wire.HeaderLength, payload.Length) ^ 0xFFFFFFFFu;
            Put32(frame, 12, crc);
            return frame;
        }

        static void Put16(byte[] b, int at, ushort v) { b[at] = (byte)v; b[at + 1] = (byte)(v >> 8); }

        static void Put32(byte[] b, int at, uint v)
        {
            for (int i = 0; i < 4; i++) b[at + i] = (byte)(v >> (8 * i));
        }

        static uint Get32(byte[] b, int at) { return (uint)(b[at] | b[at + 1] << 8 | b[at + 2] << 16 | b[at + 3] << 24); }

        /// <summary>The type id of a frame without checking anything else; 0 if too short.</summary>
        public static ushort PeekType(byte[] frame)
        {
            return frame.Length < 8 ? (ushort)0 : (ushort)(frame[6] | frame[7] << 8);
        }

        /// <summary>Decodes exactly one frame; throws <see cref="DecodeException"/>.</summary>
        public static Message Decode(byte[] frame)
        {
            if (frame.Length < Wire.HeaderLength)
                throw new DecodeException(RejectCode.Truncated, 0, "header ends early");
            for (int i = 0; i < 4; i++)
                if (frame[i] != Magic[i]) throw new DecodeException(RejectCode.BadMagic, 0, "frame does not start with VRGP");
            ushort version = (ushort)(frame[4] | frame[5] << 8);
            if (version != Wire.Version)
                throw new DecodeException(RejectCode.UnsupportedVersion, 4, "protocol version " + version + " is not 1");
            uint length = Get32(frame, 8);
            if (length > Wire.MaxPayload)
                throw new DecodeException(RejectCode.Oversize, 8, "payload of " + length + " bytes exceeds 32 MiB");
            long whole = Wire.HeaderLength + (long)length;
            if (frame.Length < whole)
                throw new DecodeException(RejectCode.Truncated, frame.Length, "frame ends early");
            if (frame.Length > whole)
                throw new DecodeException(RejectCode.TrailingBytes, (int)whole, "bytes follow the frame");
            uint crc = Crc32.Update(0xFFFFFFFFu, frame, 4, 8);
            crc = Crc32.Update(crc, frame, Wire.HeaderLength, (int)length) ^ 0xFFFFFFFFu;
            if (crc != Get32(frame, 12))
                throw new DecodeException(RejectCode.BadChecksum, 12, "checksum does not match");
            ushort type = PeekType(frame);
            if (!Enum.IsDefined(typeof(MessageType), type))
                throw new DecodeException(RejectCode.UnknownType, 6, "unknown message type " + type);
            var r = new WireReader(frame, Wire.HeaderLength, (int)length, Wire.HeaderLength);
            var m = DecodePayload((MessageType)type, r);
            r.End();
            return m;
        }

        static void EncodePayload(Message m, WireWriter w)
        {
            switch (m.Type)
            {
                case MessageType.Hello:
                {
                    var h = (Hello)m;
                    w.U16(h.ProtocolVersion);
                    w.Str(h.DeviceId);
                    w.Str(h.AppVersion);
                    w.U8((byte)h.TrackingOrigin);
                    w.U8((byte)h.InteractingHand);
                    break;
                }
                case MessageType.HeadsetPose:
                {
                    var p = (HeadsetPose)m;
                    w.I64(p.HeadsetNs);
                    w.U32(p.Seq);
                    w.Vec3(p.Position);
                    w.Quat(p.Rotation);
                    w.U8((byte)p.Tracking);
                    w.Bool(p.Recording);
                    break;
                }
                case MessageType.Hands:
                {
                    var h = (Hands)m;
                    w.I64(h.HeadsetNs);
                    w.U32(h.Seq);
                    EncodeHand(h.Left, w);
                    EncodeHand(h.Right, w);
                    break;
                }
                case MessageType.VirtualPoint:
                {
                    var v = (VirtualPoint)m;
                    w.I64(v.HeadsetNs);
                    w.U8((byte)v.Point);
                    w.U8((byte)v.Action);
                    w.Vec3(v.Position);
                    break;
                }
                case MessageType.SessionControl:
                {
                    var c = (SessionControl)m;
                    w.I64(c.HeadsetNs);
                    w.U32(c.RequestId);
                    w.U8((byte)c.Command);
                    if (c.Command == Command.SelectObject)
                    {
                        w.Str(c.ObjectId);
                        w.U8((byte)c.PartClass);
                    }
                    else if (c.Command == Command.SetView)
                    {
                        w.U16(c.ViewIndex);
                    }
                    break;
                }
                case MessageType.ClockPing:
                {
                    var p = (ClockPing)m;
                    w.U32(p.Seq);
                    w.I64(p.T1HeadsetNs);
                    break;
                }
                case MessageType.ClockPong:
                {
                    var p = (ClockPong)m;
                    w.U32(p.Seq);
                    w.I64(p.T1HeadsetNs);
                    w.I64(p.T2HostNs);
                    w.I64(p.T3HostNs);
                    w.I64(p.T4HeadsetNs);
                    break;
                }
                case MessageType.Status:
                {
                    var s = (Status)m;
                    w.I64(s.HeadsetNs);
                    w.F32(s.BatteryLevel);
                    w.Bool(s.Charging);
                    w.Bool(s.TrackingLost);
                    w.U32(s.RecentreCount);
                    break;
                }
                case MessageType.CameraInfo:
                {
                    var c = (CameraInfo)m;
                    w.I64(c.HostNs);
                    w.Str(c.Serial);
                    w.Str(c.Model);
                    w.Str(c.Firmware);
                    w.U16(c.Fps);
                    EncodeIntrinsics(c.Colour, w);
                    EncodeIntrinsics(c.Depth, w);
                    w.F32(c.DepthScaleM);
                    foreach (var v in c.Rotation) w.F32(v);
                    w.Vec3(c.TranslationM);
                    w.U8((byte)c.TimeSource);
                    break;
                }
                case MessageType.RgbdFrame:
                {
                    var f = (RgbdFrame)m;
                    w.I64(f.HostNs);
                    w.F64(f.SensorTimestampUs);
                    w.U64(f.ColourFrameNumber);
                    w.U64(f.DepthFrameNumber);
                    w.U8((byte)f.ColourEncoding);
                    w.U16(f.ColourWidth);
                    w.U16(f.ColourHeight);
                    w.Blob(f.ColourData);
                    w.U8((byte)f.DepthEncoding);
                    w.U16(f.DepthWidth);
                    w.U16(f.DepthHeight);
                    w.Bool(f.AlignedToColour);
                    w.Blob(f.DepthData);
                    break;
                }
                case MessageType.Ack:
                    w.U32(((Ack)m).RequestId);
                    break;
                case MessageType.RecordingState:
                {
                    var s = (RecordingState)m;
                    w.I64(s.HostNs);
                    w.U8((byte)s.State);
                    w.U32(s.TakeCount);
                    w.Str(s.EpisodeId);
                    break;
                }
                case MessageType.Reject:
                {
                    var r = (Reject)m;
                    w.U32(r.RequestId);
                    w.U16(r.RejectedType);
                    w.U16((ushort)r.Code);
                    w.Str(r.Reason);
                    break;
                }
            }
        }

        static void EncodeHand(Hand h, WireWriter w)
        {
            w.Bool(h.Tracked);
            w.F32(h.Confidence);
            w.F32(h.PinchStrength);
            for (int i = 0; i < Hand.JointCount; i++)
            {
                var j = h.Joints[i];
                w.Vec3(j.Position);
                w.Quat(j.Rotation);
                w.F32(j.RadiusM);
                w.U8(j.Flags);
            }
        }

        static void EncodeIntrinsics(Intrinsics i, WireWriter w)
        {
            w.U16(i.Width);
            w.U16(i.Height);
            w.F32(i.Fx);
            w.F32(i.Fy);
            w.F32(i.Cx);
            w.F32(i.Cy);
            w.U8((byte)i.Model);
            for (int k = 0; k < 5; k++) w.F32(i.Coeffs[k]);
        }

        static float In(WireReader r, string field, float lo, float hi)
        {
            int at = r.FrameOffset;
            float v = r.F32(field);
            if (v < lo || v > hi) throw new DecodeException(RejectCode.InvalidValue, at, field + " is outside " + lo + ".." + hi);
            return v;
        }

        static float Positive(WireReader r, string field)
        {
            int at = r.FrameOffset;
            float v = r.F32(field);
            if (!(v > 0)) throw new DecodeException(RejectCode.InvalidValue, at, field + " must be > 0");
            return v;
        }

        static Hand DecodeHand(WireReader r)
        {
            var h = new Hand
            {
                Tracked = r.Bool("hand.tracked"),
                Confidence = In(r, "hand.confidence", 0, 1),
                PinchStrength = In(r, "hand.pinch_strength", 0, 1),
            };
            for (int i = 0; i < Hand.JointCount; i++)
            {
                var j = new Joint();
                j.Position = r.Vec3("joint.position");
                int rotAt = r.FrameOffset;
                j.Rotation = r.Quat("joint.rotation", false);
                j.RadiusM = In(r, "joint.radius_m", 0, 1);
                int flagsAt = r.FrameOffset;
                j.Flags = r.U8("joint.flags");
                if ((j.Flags & ~JointFlags.All) != 0)
                    throw new DecodeException(RejectCode.InvalidValue, flagsAt, "joint.flags has bits 4-7 set");
                if ((j.Flags & JointFlags.OrientationValid) != 0)
                {
                    var q = j.Rotation;
                    double norm = Math.Sqrt((double)q.X * q.X + (double)q.Y * q.Y + (double)q.Z * q.Z + (double)q.W * q.W);
                    if (Math.Abs(norm - 1.0) > Wire.UnitTolerance)
                        throw new DecodeException(RejectCode.NotUnitQuaternion, rotAt, "joint.rotation is not a unit quaternion");
                }
                h.Joints[i] = j;
            }
            return h;
        }

        static Intrinsics DecodeIntrinsics(WireReader r)
        {
            int at = r.FrameOffset;
            var i = new Intrinsics { Width = r.U16("intrinsics.width"), Height = r.U16("intrinsics.height") };
            if (i.Width == 0 || i.Height == 0) throw new DecodeException(RejectCode.InvalidValue, at, "intrinsics.size is 0");
            i.Fx = Positive(r, "intrinsics.fx");
            i.Fy = Positive(r, "intrinsics.fy");
            i.Cx = r.F32("intrinsics.cx");
            i.Cy = r.F32("intrinsics.cy");
            i.Model = (DistortionModel)r.Enum("intrinsics.model", 3);
            for (int k = 0; k < 5; k++) i.Coeffs[k] = r.F32("intrinsics.coeffs");
            return i;
        }

        static void ImageLength(string field, int width, int height, int bytesPerPixel, int actual)
        {
            if ((long)width * height * bytesPerPixel != actual)
                throw new DecodeException(RejectCode.ImageSizeMismatch, 0, field + " has " + actual + " bytes");
        }

        static Message DecodePayload(MessageType type, WireReader r)
        {
            switch (type)
            {
                case MessageType.Hello:
                {
                    int at = r.FrameOffset;
                    var h = new Hello { ProtocolVersion = r.U16("protocol_version") };
                    if (h.ProtocolVersion != Wire.Version)
                        throw new DecodeException(RejectCode.InvalidValue, at, "protocol_version is not 1");
                    h.DeviceId = r.Str("device_id");
                    h.AppVersion = r.Str("app_version");
                    h.TrackingOrigin = (TrackingOrigin)r.Enum("tracking_origin", 2);
                    h.InteractingHand = (Handedness)r.Enum("interacting_hand", 1);
                    return h;
                }
                case MessageType.HeadsetPose:
                    return new HeadsetPose
                    {
                        HeadsetNs = r.I64("headset_ns"),
                        Seq = r.U32("seq"),
                        Position = r.Vec3("position"),
                        Rotation = r.Quat("rotation", true),
                        Tracking = (TrackingState)r.Enum("tracking", 2),
                        Recording = r.Bool("recording"),
                    };
                case MessageType.Hands:
                    return new Hands
                    {
                        HeadsetNs = r.I64("headset_ns"),
                        Seq = r.U32("seq"),
                        Left = DecodeHand(r),
                        Right = DecodeHand(r),
                    };
                case MessageType.VirtualPoint:
                {
                    var v = new VirtualPoint { HeadsetNs = r.I64("headset_ns") };
                    int at = r.FrameOffset;
                    byte point = r.U8("point");
                    if (point != 1 && point != 2) throw new DecodeException(RejectCode.InvalidValue, at, "point has no value " + point);
                    v.Point = (AxisPoint)point;
                    v.Action = (PointAction)r.Enum("action", 2);
                    v.Position = r.Vec3("position");
                    return v;
                }
                case MessageType.SessionControl:
                {
                    var c = new SessionControl { HeadsetNs = r.I64("headset_ns"), RequestId = r.U32("request_id") };
                    c.Command = (Command)r.Enum("command", 4);
                    if (c.Command == Command.SelectObject)
                    {
                        c.ObjectId = r.Str("object_id");
                        c.PartClass = (PartClass)r.Enum("part_class", 5);
                    }
                    else if (c.Command == Command.SetView)
                    {
                        c.ViewIndex = r.U16("view_index");
                    }
                    return c;
                }
                case MessageType.ClockPing:
                    return new ClockPing { Seq = r.U32("seq"), T1HeadsetNs = r.I64("t1_headset_ns") };
                case MessageType.ClockPong:
                    return new ClockPong
                    {
                        Seq = r.U32("seq"),
                        T1HeadsetNs = r.I64("t1_headset_ns"),
                        T2HostNs = r.I64("t2_host_ns"),
                        T3HostNs = r.I64("t3_host_ns"),
                        T4HeadsetNs = r.I64("t4_headset_ns"),
                    };
                case MessageType.Status:
                {
                    var s = new Status { HeadsetNs = r.I64("headset_ns") };
                    int at = r.FrameOffset;
                    s.BatteryLevel = r.F32("battery_level");
                    if (!(s.BatteryLevel == -1 || (s.BatteryLevel >= 0 && s.BatteryLevel <= 1)))
                        throw new DecodeException(RejectCode.InvalidValue, at, "battery_level is not -1 or 0..1");
                    s.Charging = r.Bool("charging");
                    s.TrackingLost = r.Bool("tracking_lost");
                    s.RecentreCount = r.U32("recentre_count");
                    return s;
                }
                case MessageType.CameraInfo:
                {
                    var c = new CameraInfo
                    {
                        HostNs = r.I64("host_ns"),
                        Serial = r.Str("serial"),
                        Model = r.Str("model"),
                        Firmware = r.Str("firmware"),
                    };
                    int at = r.FrameOffset;
                    c.Fps = r.U16("fps");
                    if (c.Fps == 0) throw new DecodeException(RejectCode.InvalidValue, at, "fps is 0");
                    c.Colour = DecodeIntrinsics(r);
                    c.Depth = DecodeIntrinsics(r);
                    c.DepthScaleM = Positive(r, "depth_scale_m");
                    for (int k = 0; k < 9; k++) c.Rotation[k] = r.F32("colour_from_depth.rotation");
                    c.TranslationM = r.Vec3("colour_from_depth.translation_m");
                    c.TimeSource = (TimeSource)r.Enum("time_source", 2);
                    return c;
                }
                case MessageType.RgbdFrame:
                {
                    var f = new RgbdFrame
                    {
                        HostNs = r.I64("host_ns"),
                        SensorTimestampUs = r.F64("sensor_timestamp_us"),
                        ColourFrameNumber = r.U64("colour_frame_number"),
                        DepthFrameNumber = r.U64("depth_frame_number"),
                    };
                    int at = r.FrameOffset;
                    byte enc = r.U8("colour.encoding");
                    if (enc != 1 && enc != 2) throw new DecodeException(RejectCode.InvalidValue, at, "colour.encoding has no value " + enc);
                    f.ColourEncoding = (ColourEncoding)enc;
                    f.ColourWidth = r.U16("colour.width");
                    f.ColourHeight = r.U16("colour.height");
                    f.ColourData = r.Blob("colour.data");
                    if (f.ColourEncoding == ColourEncoding.Rgb8)
                        ImageLength("colour.data", f.ColourWidth, f.ColourHeight, 3, f.ColourData.Length);
                    else if (f.ColourData.Length < 4 || f.ColourData[0] != 0xFF || f.ColourData[1] != 0xD8)
                        throw new DecodeException(RejectCode.ImageSizeMismatch, 0, "colour.data is not a JPEG");
                    at = r.FrameOffset;
                    if (r.U8("depth.encoding") != 1) throw new DecodeException(RejectCode.InvalidValue, at, "depth.encoding is not z16");
                    f.DepthWidth = r.U16("depth.width");
                    f.DepthHeight = r.U16("depth.height");
                    f.AlignedToColour = r.Bool("depth.aligned_to_colour");
                    f.DepthData = r.Blob("depth.data");
                    ImageLength("depth.data", f.DepthWidth, f.DepthHeight, 2, f.DepthData.Length);
                    if (f.AlignedToColour && (f.DepthWidth != f.ColourWidth || f.DepthHeight != f.ColourHeight))
                        throw new DecodeException(RejectCode.ImageSizeMismatch, 0, "aligned depth and colour sizes differ");
                    return f;
                }
                case MessageType.Ack:
                    return new Ack { RequestId = r.U32("request_id") };
                case MessageType.RecordingState:
                    return new RecordingState
                    {
                        HostNs = r.I64("host_ns"),
                        State = (RecState)r.Enum("state", 3),
                        TakeCount = r.U32("take_count"),
                        EpisodeId = r.Str("episode_id"),
                    };
                case MessageType.Reject:
                {
                    var j = new Reject { RequestId = r.U32("request_id"), RejectedType = r.U16("rejected_type") };
                    int at = r.FrameOffset;
                    ushort code = r.U16("code");
                    if (code < 1 || code > 15) throw new DecodeException(RejectCode.InvalidValue, at, "code has no value " + code);
                    j.Code = (RejectCode)code;
                    j.Reason = r.Str("reason");
                    return j;
                }
            }
            throw new DecodeException(RejectCode.UnknownType, 6, "unknown message type");
        }
    }
}
